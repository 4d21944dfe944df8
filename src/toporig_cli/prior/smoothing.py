"""Averaging the carried deltas over the head's edges without crossing a part or a seam.

Closest points jump between template triangles, so neighbouring head vertices can draw motion
from template points that are not neighbours: the carried target then folds or tears there.
One-ring averaging repairs that, but everywhere it also blurs motion that is sharp and right,
the more so the coarser the head (two passes span about four edges, a centimetre on a 4k-vertex
head). ``smooth_folds`` averages only around the faces a target folds or tears;
``smooth_within`` averages everywhere (the classical ``rbf`` baseline).

Both average over edges within one part that do not join the two sides of a seam (both ends
labelled, differently: upper and lower lip never average).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from toporig_cli.core.geometry import k_ring, vertex_adjacency
from toporig_cli.core.threads import each


def _side_mean(faces: np.ndarray, group: np.ndarray, label: np.ndarray, num_vertices: int,
               frozen: np.ndarray | None = None) -> sp.csr_matrix:
    """(V, V) d <- (d + mean of one-ring neighbours) / 2 over the allowed edges (and none
    touching a ``frozen`` vertex)."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    la, lb = label[e[:, 0]], label[e[:, 1]]
    keep = (group[e[:, 0]] == group[e[:, 1]]) & ~((la > 0) & (lb > 0) & (la != lb))
    if frozen is not None:
        keep &= ~frozen[e[:, 0]] & ~frozen[e[:, 1]]
    e = e[keep]
    v = num_vertices
    adj = sp.coo_matrix((np.ones(2 * len(e)), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])),
                        shape=(v, v)).tocsr()
    adj.data[:] = 1.0
    deg = np.asarray(adj.sum(1)).ravel()
    return (sp.diags(np.where(deg > 0, 0.5 / np.maximum(deg, 1), 0.0)) @ adj
            + sp.diags(np.where(deg > 0, 0.5, 1.0))).tocsr()


def smooth_within(deltas: np.ndarray, faces: np.ndarray, group: np.ndarray, label: np.ndarray,
                  frozen: np.ndarray, passes: int) -> np.ndarray:
    """``passes`` rounds of one-ring averaging of every vertex of (K, V, 3) ``deltas``;
    ``frozen`` (V,) vertices keep theirs."""
    if passes <= 0 or len(faces) == 0:
        return deltas
    v = deltas.shape[1]
    mean = _side_mean(faces, group, label, v, frozen)
    flat = np.moveaxis(deltas, 1, 0).reshape(v, -1)
    for _ in range(passes):
        flat = mean @ flat
    return np.moveaxis(flat.reshape(v, *deltas.shape[:1], 3), 0, 1).astype(np.float32)


def torn_faces(vertices: np.ndarray, faces: np.ndarray, delta: np.ndarray,
               stretch: float) -> np.ndarray:
    """(F,) bool: the faces that (V, 3) ``delta`` folds (normal turned past 90 deg) or tears
    (an edge grows past ``stretch`` x its neutral length)."""
    return _tear_test(vertices, faces, stretch)(delta)


def _tear_test(vertices: np.ndarray, faces: np.ndarray, stretch: float):
    """``torn_faces`` as a function of the delta alone, the neutral's normals and edge lengths
    computed once.

    Only faces that could fold or tear are tested. A corner moving at most ``m`` changes an
    edge by at most 2m and the normal ``n0 = e1 x e2`` by at most 2m(|e1| + |e2|) + 4m^2, so a
    face whose largest corner motion keeps 2m within (stretch - 1) x its shortest edge and that
    normal change below |n0| can do neither (most of a head, for most controls). ``m`` is taken
    a few rounding units of the coordinates larger, since the full test adds the delta to the
    positions in floating point: a sliver far from the origin is tested, not skipped."""
    v0 = np.asarray(vertices, np.float64)
    a, b, c = faces[:, 0], faces[:, 1], faces[:, 2]
    e1, e2 = v0[b] - v0[a], v0[c] - v0[a]
    n0 = np.cross(e1, e2)
    edges = ((a, b), (b, c), (c, a))
    lengths = [np.linalg.norm(v0[p] - v0[q], axis=1) for p, q in edges]
    limits = [stretch * np.maximum(length, 1e-12) for length in lengths]
    slack = 1.0 - 1e-6  # relative rounding of the products
    stretch_room = (stretch - 1.0) * np.minimum.reduce(lengths) * slack
    area2 = np.linalg.norm(n0, axis=1) * slack
    spans = np.linalg.norm(e1, axis=1) + np.linalg.norm(e2, axis=1)
    eps = np.finfo(np.float64).eps
    area2 -= 8 * eps * spans * spans  # the cross product rounds relative to its edges
    extent = float(np.abs(v0).max()) if len(v0) else 0.0

    def torn(delta: np.ndarray) -> np.ndarray:
        delta = np.asarray(delta, np.float64)  # as the full test adds it (float32 upcast)
        speed = np.linalg.norm(delta, axis=1)
        # absolute rounding of v0 + delta and of its differences, per coordinate
        ulps = 16 * eps * (extent + float(np.nanmax(speed, initial=0.0)))
        move = speed[faces].max(1) + ulps
        maybe = np.flatnonzero((2 * move > stretch_room)
                               | (2 * move * spans + 4 * move * move >= area2))
        f = faces[maybe]
        v1 = v0[f] + delta[f]  # (n, corner, 3)
        hit = np.einsum("fc,fc->f", n0[maybe],
                        np.cross(v1[:, 1] - v1[:, 0], v1[:, 2] - v1[:, 0])) < 0
        for (i, j), limit in zip(((0, 1), (1, 2), (2, 0)), limits):
            hit |= np.linalg.norm(v1[:, i] - v1[:, j], axis=1) > limit[maybe]
        bad = np.zeros(len(faces), bool)
        bad[maybe] = hit
        return bad

    return torn


def smooth_folds(deltas: np.ndarray, vertices: np.ndarray, faces: np.ndarray,
                 group: np.ndarray, label: np.ndarray, frozen: np.ndarray, passes: int,
                 rings: int, stretch: float) -> np.ndarray:
    """Per control of (K, V, 3) ``deltas``, ``passes`` rounds of one-ring averaging of the
    vertices within ``rings`` of the faces it folds or tears (``torn_faces``); the vertices
    around them stay as they are but feed the average; ``frozen`` (V,) ones never move."""
    if passes <= 0 or len(faces) == 0:
        return deltas
    v = len(vertices)
    mean = _side_mean(faces, group, label, v)
    ring = vertex_adjacency(faces, v)
    torn = _tear_test(vertices, faces, stretch)
    out = np.array(deltas, np.float32)

    def smooth(k: int) -> None:
        bad = torn(out[k])
        if not bad.any():
            return
        near = k_ring(faces, v, np.unique(faces[bad]), rings, adjacency=ring)
        idx = np.flatnonzero(near & ~frozen)
        rows = mean[idx]
        d = out[k].astype(np.float64)
        for _ in range(passes):
            d[idx] = rows @ d
        out[k] = d

    each(smooth, range(len(out)))
    return out
