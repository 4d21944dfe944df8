"""Pure mesh geometry on welded triangle meshes: normals, edges, adjacency, normalization, and
the sphere fit of an eyeball.

Dimension letters: V vertices, F triangles, E undirected edges.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3) area-weighted (unnormalized) face normals of (V, 3) vertices, (F, 3) faces."""
    tri = vertices[faces]
    return np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit area-weighted vertex normals of (V, 3) vertices, or of a batch (..., V, 3) sharing
    (F, 3) faces; isolated vertices get (0, 0, 0). The project's one vertex-normal function."""
    v = np.asarray(vertices, np.float64)
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    if len(faces) == 0:
        return np.zeros_like(v)
    a, b, c = (np.take(v, faces[:, i], axis=-2) for i in range(3))
    fn = np.cross(b - a, c - a)  # (..., F, 3), length = 2 * area
    nv = v.shape[-2]
    inc = sp.csr_matrix((np.ones(faces.size), (faces.reshape(-1),
                                               np.repeat(np.arange(len(faces)), 3))),
                        shape=(nv, len(faces)))
    lead = fn.shape[:-2]
    flat = np.moveaxis(fn, -2, 0).reshape(len(faces), -1)
    acc = np.moveaxis(np.asarray(inc @ flat).reshape((nv, *lead, 3)), 0, -2)
    norm = np.linalg.norm(acc, axis=-1, keepdims=True)
    return np.divide(acc, norm, out=np.zeros_like(acc), where=norm > 0)


def edge_counts(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(E, 2) int64 undirected edges of (F, 3) triangles, each once, i < j, in lexicographic
    order, and (E,) how many triangles use each."""
    f = np.asarray(faces, np.int64)
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    if not len(e):
        return np.zeros((0, 2), np.int64), np.zeros(0, np.int64)
    # one int64 key per edge: a 1-D unique, several times faster than np.unique(axis=0)
    n = int(e.max()) + 1
    keys, count = np.unique(e[:, 0] * n + e[:, 1], return_counts=True)
    return np.stack([keys // n, keys % n], axis=1), count


def unique_edges(faces: np.ndarray) -> np.ndarray:
    """(E, 2) int64 undirected edges of (F, 3) triangles, each once, i < j."""
    return edge_counts(faces)[0]


def mean_adjacency(num_vertices: int, edges: np.ndarray) -> sp.csr_matrix:
    """(V, V) row-normalized adjacency with self-loops: ``A @ x`` is the one-ring mean of x
    over each vertex and its neighbours (paper Eq. 6 and 10)."""
    rows = np.concatenate([edges[:, 0], edges[:, 1], np.arange(num_vertices)])
    cols = np.concatenate([edges[:, 1], edges[:, 0], np.arange(num_vertices)])
    a = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(num_vertices, num_vertices))
    deg = np.asarray(a.sum(axis=1)).ravel()
    return sp.diags(1.0 / deg) @ a


def normalize_positions(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Centre on the centroid and scale by the largest distance from it (paper §3.2).

    Returns (V, 3) normalized positions, the (3,) centroid and the scale, so that
    ``vertices = normalized * scale + centroid``.
    """
    centroid = vertices.mean(axis=0)
    centered = vertices - centroid
    scale = float(np.linalg.norm(centered, axis=1).max()) or 1.0
    return centered / scale, centroid, scale


def vertex_adjacency(faces: np.ndarray, num_vertices: int) -> sp.csr_matrix:
    """(V, V) bool: which vertices share an edge."""
    edges = unique_edges(faces)
    return sp.csr_matrix((np.ones(2 * len(edges), bool),
                          (np.r_[edges[:, 0], edges[:, 1]], np.r_[edges[:, 1], edges[:, 0]])),
                         shape=(num_vertices, num_vertices))


def k_ring(faces: np.ndarray, num_vertices: int, seeds: np.ndarray, hops: int,
           adjacency: sp.csr_matrix | None = None) -> np.ndarray:
    """(V,) bool: vertices within ``hops`` mesh hops of the ``seeds`` vertex ids (pass
    ``vertex_adjacency`` when asking many times on one mesh)."""
    a = adjacency if adjacency is not None else vertex_adjacency(faces, num_vertices)
    mask = np.zeros(num_vertices, bool)
    mask[seeds] = True
    for _ in range(hops):
        mask = mask | (a @ mask)
    return mask


def fit_sphere(points: np.ndarray, trim: float = 0.15, iterations: int = 2
               ) -> tuple[np.ndarray, float, float]:
    """Least-squares sphere through (n, 3) points, then refit on the ``1 - trim`` best points.

    The algebraic fit |x|^2 = 2 c.x + (r^2 - |c|^2) is linear; trimming drops bulges (a cornea)
    and stray vertices. Returns centre (3,), radius and the RMS of |x - c| - r over the points
    kept in the last round.
    """
    pts = np.asarray(points, float)
    if len(pts) < 4:
        raise ValueError(f"a sphere needs at least 4 points, got {len(pts)}")
    keep = np.ones(len(pts), bool)
    for it in range(iterations + 1):
        p = pts[keep]
        a = np.c_[2 * p, np.ones(len(p))]
        sol, *_ = np.linalg.lstsq(a, (p ** 2).sum(1), rcond=None)
        center = sol[:3]
        radius = float(np.sqrt(max(sol[3] + center @ center, 0.0)))
        res = np.abs(np.linalg.norm(pts - center, axis=1) - radius)
        if it < iterations and trim > 0:
            keep = res <= np.quantile(res, 1.0 - trim)
            if keep.sum() < 4:
                break
    rms = float(np.sqrt(np.mean(res[keep] ** 2)))
    return center, radius, rms
