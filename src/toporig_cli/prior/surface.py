"""Closest points on a triangle surface, vectorized: the correspondence every prior is built on.

``TriangleIndex`` holds a surface's triangles (or a subset) and a k-d tree of their centroids,
so a caller that queries the same surface several times (the registration's rounds, the
identity fit's) builds the tree once; ``closest_on_surface`` is the one-shot form.

Dimension letters: M query points, T triangles, C candidate triangles per query.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from toporig_cli.core.threads import blocks, each

QUERY_CHUNK = 4096
"""Most queries per block of ``TriangleIndex.closest``: blocks run on two threads, and their
(block, candidates) temporaries stay in cache."""


def unit_face_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(T, 3) unit normals of triangles (zero for degenerate ones)."""
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.maximum(length, 1e-30)


def closest_point_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray,
                            c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest points of (..., 3) points on (..., 3)-cornered triangles (Ericson, vectorized).

    Returns points (..., 3) and barycentrics (..., 3) w.r.t. (a, b, c).
    """
    ab, ac, ap = b - a, c - a, p - a
    d1 = np.einsum("...i,...i->...", ab, ap)
    d2 = np.einsum("...i,...i->...", ac, ap)
    bp = p - b
    d3 = np.einsum("...i,...i->...", ab, bp)
    d4 = np.einsum("...i,...i->...", ac, bp)
    cp = p - c
    d5 = np.einsum("...i,...i->...", ab, cp)
    d6 = np.einsum("...i,...i->...", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    eps = 1e-30

    def ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
        return num / np.where(np.abs(den) < eps, eps, den)

    denom = va + vb + vc
    v_in, w_in = ratio(vb, denom), ratio(vc, denom)
    t_bc = ratio(d4 - d3, (d4 - d3) + (d5 - d6))
    t_ac = ratio(d2, d2 - d6)
    t_ab = ratio(d1, d1 - d3)
    # Voronoi regions, the first that holds wins: corners, then edges, then the interior
    regions = [(d1 <= 0) & (d2 <= 0), (d3 >= 0) & (d4 <= d3), (d6 >= 0) & (d5 <= d6),
               (vc <= 0) & (d1 >= 0) & (d3 <= 0), (vb <= 0) & (d2 >= 0) & (d6 <= 0),
               (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)]
    one, zero = np.ones_like(d1), np.zeros_like(d1)
    bv = np.select(regions, [zero, one, zero, t_ab, zero, 1 - t_bc], v_in)
    bw = np.select(regions, [zero, zero, one, zero, t_ac, t_bc], w_in)
    bu = np.select(regions, [one, zero, zero, 1 - t_ab, 1 - t_ac, zero], 1.0 - v_in - w_in)
    bary = np.clip(np.stack([bu, bv, bw], axis=-1), 0.0, 1.0)
    bary /= np.maximum(bary.sum(-1, keepdims=True), eps)
    pts = bary[..., :1] * a + bary[..., 1:2] * b + bary[..., 2:3] * c
    return pts, bary


def at_points(table: np.ndarray, corners: np.ndarray, bary: np.ndarray,
              dtype: type = np.float32) -> np.ndarray:
    """(K, M, C) values of per-vertex ``table`` (K, N, C) at M surface points given by their
    triangles' ``corners`` (M, 3) and ``bary`` (M, 3), in ``dtype``: one sparse (M, N) product
    for all K rows (a tenth of the time of gathering (K, M, 3, C) corner values; the same
    sums, in the same order)."""
    import scipy.sparse as sp

    k, n, c = table.shape
    m = len(corners)
    weights = sp.csr_matrix((np.asarray(bary, dtype).ravel(),
                             np.asarray(corners, np.int64).ravel(), np.arange(0, 3 * m + 1, 3)),
                            shape=(m, n))
    flat = np.ascontiguousarray(np.asarray(table, dtype).transpose(1, 0, 2)).reshape(n, -1)
    return np.ascontiguousarray((weights @ flat).reshape(m, k, c).transpose(1, 0, 2))


class TriangleIndex:
    """The triangles ``allowed`` (T,) bool of a surface (all by default), with a k-d tree of
    their centroids, for repeated closest-point queries on the same surface."""

    def __init__(self, src_v: np.ndarray, src_f: np.ndarray,
                 allowed: np.ndarray | None = None) -> None:
        self.vertices = np.asarray(src_v, np.float64)
        self.faces = np.asarray(src_f, np.int64)
        self.tri_ids = np.arange(len(self.faces)) if allowed is None else np.nonzero(allowed)[0]
        self.corners = self.vertices[self.faces[self.tri_ids]]  # (T_allowed, 3, 3)
        centroids = self.corners.mean(axis=1)
        # unbalanced: built in half the time, and a k-nearest query answers the same
        self.tree = cKDTree(centroids, balanced_tree=False) if len(self.tri_ids) else None
        self.radius = np.linalg.norm(self.corners - centroids[:, None], axis=2).max(
            axis=1, initial=0.0)
        self._normals: np.ndarray | None = None

    @property
    def normals(self) -> np.ndarray:
        """(T_allowed, 3) unit normals of the indexed triangles."""
        if self._normals is None:
            self._normals = unit_face_normals(self.vertices, self.faces[self.tri_ids])
        return self._normals

    def closest(self, query: np.ndarray, query_normals: np.ndarray | None = None, k: int = 16,
                normal_min: float = 0.35, normal_penalty: float = np.inf
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``closest_on_surface`` on the indexed triangles."""
        query = np.asarray(query, np.float64)
        m = len(query)
        if m == 0 or self.tree is None:
            return (np.full(m, -1, np.int64), np.zeros((m, 3)), np.full(m, np.inf),
                    np.zeros(m, bool))
        k = min(k, len(self.tri_ids))
        face, dist = np.empty(m, np.int64), np.empty(m)
        bary, compatible = np.empty((m, 3)), np.empty(m, bool)

        def chunk(part: slice) -> None:
            face[part], bary[part], dist[part], compatible[part] = self._closest(
                query[part], None if query_normals is None else query_normals[part], k,
                normal_min, normal_penalty)

        each(chunk, blocks(m, QUERY_CHUNK))
        return face, bary, dist, compatible

    def _closest(self, query: np.ndarray, query_normals: np.ndarray | None, k: int,
                 normal_min: float, normal_penalty: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        m = len(query)
        centroid_dist, idx = self.tree.query(query, k=k)
        idx, centroid_dist = idx.reshape(m, k), centroid_dist.reshape(m, k)
        compatible = np.ones(m, bool)
        penalized = np.zeros((m, k), bool)
        if query_normals is not None:
            ok = np.einsum("mci,mi->mc", self.normals[idx], query_normals) >= normal_min
            compatible = ok.any(axis=1)
            penalized = ~ok & compatible[:, None]
        extra = np.where(penalized, normal_penalty, 0.0)
        # A centroid lies on its triangle, so the nearest one bounds the answer from above, and
        # a triangle no nearer than its centroid's distance less its radius cannot beat it:
        # only the candidates that can win are solved (about half of them near a surface).
        bound = (centroid_dist + extra).min(axis=1, keepdims=True)
        lower = centroid_dist - self.radius[idx] + extra
        rows, cols = np.nonzero(lower <= bound + 1e-5 * (np.abs(bound) + self.radius[idx]))
        local = self.corners[idx[rows, cols]]
        local -= query[rows, None, :]
        # single precision about each query point: 3x faster, ~1e-7 of the local distances
        local = local.astype(np.float32)
        pts, bary = closest_point_triangles(np.zeros((len(rows), 3), np.float32), local[:, 0],
                                            local[:, 1], local[:, 2])
        dist = np.linalg.norm(pts, axis=-1)
        scored = np.full((m, k), np.inf, np.float32)
        scored[rows, cols] = np.where(penalized[rows, cols], dist + normal_penalty, dist)
        pair = np.zeros((m, k), np.int64)
        pair[rows, cols] = np.arange(len(rows))
        r = np.arange(m)
        best = np.argmin(scored, axis=1)
        chosen = pair[r, best]
        return (self.tri_ids[idx[r, best]], bary[chosen].astype(np.float64),
                dist[chosen].astype(np.float64), compatible)


def closest_on_surface(src_v: np.ndarray, src_f: np.ndarray, query: np.ndarray,
                       query_normals: np.ndarray | None = None,
                       allowed: np.ndarray | None = None, k: int = 16,
                       normal_min: float = 0.35,
                       normal_penalty: float = np.inf) -> tuple[np.ndarray, np.ndarray,
                                                                np.ndarray, np.ndarray]:
    """Closest point of each query (M, 3) on the source triangles ``allowed`` (T,) bool.

    Candidates are the ``k`` triangles with the nearest centroids. With ``query_normals``,
    candidates whose normal disagrees (dot < ``normal_min``) count ``normal_penalty`` farther
    (infinitely by default: skipped unless none agrees).
    Returns face (M,), bary (M, 3), dist (M,), compatible (M,) bool.
    """
    return TriangleIndex(src_v, src_f, allowed).closest(query, query_normals, k, normal_min,
                                                        normal_penalty)
