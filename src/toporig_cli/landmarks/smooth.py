"""A smooth stand-in surface for rendering low-poly heads to the face detector.

On a head of a few thousand triangles the lids, lips and nose are faceted, and MediaPipe's
landmarks move with the facets (detection suite, "decimated": 3.3 mm median error against
1.7 mm on the same heads at full resolution). One Loop subdivision step
(``loop_subdivide``) is rendered in place of such a mesh; every hit is mapped back to the input
triangle and barycentrics it lies over (``Subdivision.to_parent``), so colours, textures and
cavity shading still come from the input mesh, and the landmarks are still lifted onto the
input surface (``lift``), never onto the stand-in.

Dimension letters: V / F input vertices / triangles, E edges, V2 / F2 of the subdivision.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SMOOTH_BELOW = 15_000
"""Meshes with fewer triangles are rendered through ``loop_subdivide`` and detected in two
looks (``pipeline``). Six ICT identities decimated, orientation given, median error against
the carried answer: 3.22 -> 2.28 mm at 3k faces, 2.63 -> 2.00 at 5k, 1.78 -> 1.66 at 10k,
1.70 -> 1.70 at 19k. Not above 15k: on ``examples/cartoon.glb`` (18.9k faces, stylized, sharp
lips) the smoothed render moved the landmarks 0.8 mm (median, max 7.5) and ``eval --heads``
lost 5 of 39 controls for every method (rbf 0.564 -> 0.436; 0.462 with the second look off).
Two Loop steps below 6k faces gained nothing (six "decimated" suite cases, searched as the CLI
does: 2.54 -> 2.53 mm median); the carried answer is only 0.28 mm (median) off those heads'
surfaces, so the rest is the detector on a head that has lost its lid and lip detail."""

CHILD_CORNERS = np.array([[[1, 0, 0], [.5, .5, 0], [.5, 0, .5]],
                          [[.5, .5, 0], [0, 1, 0], [0, .5, .5]],
                          [[.5, 0, .5], [0, .5, .5], [0, 0, 1]],
                          [[.5, .5, 0], [0, .5, .5], [.5, 0, .5]]])
"""(4, 3, 3) barycentrics, in the parent triangle, of the corners of its four children."""


@dataclass
class Subdivision:
    """One Loop step of a mesh.

    Attributes:
        vertices: (V2, 3) float64; faces: (F2, 3) int64, F2 = 4 F.
        parent: (F2,) int64 input triangle of every child triangle.
        corners: (F2, 3, 3) barycentrics of every child's corners in its parent.
    """

    vertices: np.ndarray
    faces: np.ndarray
    parent: np.ndarray
    corners: np.ndarray

    def to_parent(self, face: np.ndarray, bary: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Hits on child triangles ``face`` (N,) at ``bary`` (N, 3) -> (input triangles (N,),
        barycentrics in them (N, 3))."""
        return self.parent[face], np.einsum("nk,nkc->nc", bary, self.corners[face])


def loop_subdivide(vertices: np.ndarray, faces: np.ndarray) -> Subdivision:
    """One Loop subdivision step (Warren's weights). Edges with one face, or more than two,
    are creases: their midpoints are plain midpoints and their vertices follow the crease
    (3/4 self + 1/8 each crease neighbour; a vertex on more or fewer than two crease edges
    stays put)."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    n, nf = len(v), len(f)
    half = f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)  # (3F, 2): edge k of face i at 3 i + k
    opposite = f[:, [2, 0, 1]].reshape(-1)
    edges, edge_of, count = np.unique(np.sort(half, 1), axis=0, return_inverse=True,
                                      return_counts=True)
    edge_of = edge_of.reshape(-1)
    inner = count == 2
    far = np.stack([np.bincount(edge_of, v[opposite, c], len(edges)) for c in range(3)], 1)
    ends = v[edges[:, 0]] + v[edges[:, 1]]
    odd = np.where(inner[:, None], 0.375 * ends + 0.125 * far, 0.5 * ends)

    both = np.r_[edges, edges[:, ::-1]]  # (2E, 2) directed
    valence = np.bincount(both[:, 0], minlength=n).astype(np.float64)
    ring = np.stack([np.bincount(both[:, 0], v[both[:, 1], c], n) for c in range(3)], 1)
    beta = np.where(valence > 3, 3.0 / (8.0 * np.maximum(valence, 1)), 3.0 / 16.0)
    even = (1.0 - valence * beta)[:, None] * v + beta[:, None] * ring
    crease = np.r_[edges[~inner], edges[~inner, ::-1]]
    degree = np.bincount(crease[:, 0], minlength=n)
    crease_ring = np.stack([np.bincount(crease[:, 0], v[crease[:, 1], c], n) for c in range(3)],
                           1)
    even = np.where((degree == 2)[:, None], 0.75 * v + 0.125 * crease_ring, even)
    even = np.where(((degree > 0) & (degree != 2))[:, None], v, even)

    mid = n + edge_of.reshape(nf, 3)  # (F, 3) vertex ids of the midpoints of edges 01, 12, 20
    a, b, c = f.T
    m01, m12, m20 = mid.T
    children = np.stack([np.c_[a, m01, m20], np.c_[m01, b, m12], np.c_[m20, m12, c],
                         np.c_[m01, m12, m20]], 1).reshape(-1, 3)
    return Subdivision(vertices=np.r_[even, odd], faces=children,
                       parent=np.repeat(np.arange(nf), 4),
                       corners=np.tile(CHILD_CORNERS, (nf, 1, 1)))
