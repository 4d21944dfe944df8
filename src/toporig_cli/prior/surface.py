"""Closest points on a triangle surface, vectorized: the correspondence every prior is built on.

Dimension letters: M query points, T triangles, C candidate triangles per query.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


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
    # interior
    denom = va + vb + vc
    denom = np.where(np.abs(denom) < eps, eps, denom)
    v = vb / denom
    w = vc / denom
    bary = np.stack([1.0 - v - w, v, w], axis=-1)

    def setb(mask: np.ndarray, u: np.ndarray, vv: np.ndarray, ww: np.ndarray) -> None:
        bary[mask] = np.stack([u, vv, ww], axis=-1)[mask]

    # edge regions (checked before vertex regions so vertices win, as in Ericson's order)
    m_bc = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
    t = (d4 - d3) / np.where(np.abs((d4 - d3) + (d5 - d6)) < eps, eps, (d4 - d3) + (d5 - d6))
    setb(m_bc, np.zeros_like(t), 1 - t, t)
    m_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    t = d2 / np.where(np.abs(d2 - d6) < eps, eps, d2 - d6)
    setb(m_ac, 1 - t, np.zeros_like(t), t)
    m_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    t = d1 / np.where(np.abs(d1 - d3) < eps, eps, d1 - d3)
    setb(m_ab, 1 - t, t, np.zeros_like(t))
    one, zero = np.ones_like(d1), np.zeros_like(d1)
    setb((d6 >= 0) & (d5 <= d6), zero, zero, one)
    setb((d3 >= 0) & (d4 <= d3), zero, one, zero)
    setb((d1 <= 0) & (d2 <= 0), one, zero, zero)
    bary = np.clip(bary, 0.0, 1.0)
    bary /= np.maximum(bary.sum(-1, keepdims=True), eps)
    pts = bary[..., :1] * a + bary[..., 1:2] * b + bary[..., 2:3] * c
    return pts, bary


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
    tri_ids = np.arange(len(src_f)) if allowed is None else np.nonzero(allowed)[0]
    m = len(query)
    if m == 0 or len(tri_ids) == 0:
        return (np.full(m, -1, np.int64), np.zeros((m, 3)), np.full(m, np.inf),
                np.zeros(m, bool))
    tris = src_f[tri_ids]
    cent = src_v[tris].mean(axis=1)
    k = min(k, len(tri_ids))
    _, idx = cKDTree(cent).query(query, k=k)
    idx = idx.reshape(m, k)
    cand = tri_ids[idx]  # (M, C)
    # single precision about each query point: 3x faster, ~1e-7 of the local distances
    local = (src_v[src_f[cand]] - query[:, None, None, :]).astype(np.float32)  # (M, C, 3, 3)
    pts, bary = closest_point_triangles(np.zeros((m, 1, 3), np.float32), local[:, :, 0],
                                        local[:, :, 1], local[:, :, 2])
    dist = np.linalg.norm(pts, axis=-1).astype(np.float64)  # (M, C)
    bary = bary.astype(np.float64)
    compatible = np.ones(m, bool)
    if query_normals is not None:
        fn = unit_face_normals(src_v, src_f)[cand]  # (M, C, 3)
        ok = np.einsum("mci,mi->mc", fn, query_normals) >= normal_min
        compatible = ok.any(axis=1)
        dist_eff = np.where(ok | ~compatible[:, None], dist, dist + normal_penalty)
    else:
        dist_eff = dist
    best = np.argmin(dist_eff, axis=1)
    rows = np.arange(m)
    return cand[rows, best], bary[rows, best], dist[rows, best], compatible
