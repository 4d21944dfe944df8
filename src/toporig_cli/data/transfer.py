"""Displacement transfer from an ICT-topology identity onto a new mesh of the same surface
(paper App. A, adapted) and its semantic corrections; its own error is measured by
``data.transfer_error``.

Dimension letters: N source vertices, T source triangles, M target vertices, K controls,
C candidate triangles per target vertex.

Correspondence: each target vertex takes the closest point on the source surface among
triangles of the same part (eyeballs never take skin motion) whose normal agrees with the target
vertex normal (upper and lower lips or lids never mix), and, in a band around the lip contact
line, of the same lip side (upper/lower lip split from ICT's jawOpen motion). Deltas are
barycentric there. Where the target vertex lies off the source surface (Loop smoothing, decimation
of curved parts) the result blends into Gaussian-weighted interpolation of normal-compatible
source vertices, with a maximum distance. Eye-region controls are then masked to their ICT
support (eyelid masks).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from toporig_cli.controls import ICT_NAMES
from toporig_cli.core.geometry import vertex_normals
from toporig_cli.prior.surface import closest_on_surface

EYE_MASKED: tuple[str, ...] = tuple(n for n in ICT_NAMES if n.startswith("eye"))
"""Controls whose transferred motion is restricted to their ICT support (eyelid masks)."""


@dataclass
class TransferConfig:
    """Lengths are in source units (ICT cm for our identities)."""

    candidates: int = 16
    normal_min: float = 0.35  # cos of the largest normal disagreement allowed (~70 deg)
    normal_penalty: float = 0.1  # an incompatible triangle must be this much closer to win
    on_surface: float = 0.03  # distances below this are pure barycentric
    blend_width: float = 0.05  # fully Gaussian above on_surface + blend_width
    sigma_min: float = 0.15
    neighbours: int = 16
    max_distance: float = 1.5  # farther target vertices get no motion
    lip_band: float = 0.6  # half-height of the lip-side band around the contact line
    eye_mask_radius: float = 1.0
    eye_support: float = 0.005  # fraction of a control's max motion that defines its support


@dataclass
class Correspondence:
    """Attributes: face (M,) int64 source triangle, bary (M, 3) float64, dist (M,) float64,
    gaussian (M,) float64 blend weight of the Gaussian part, compatible (M,) bool (a
    normal-compatible triangle was found)."""

    face: np.ndarray
    bary: np.ndarray
    dist: np.ndarray
    gaussian: np.ndarray
    compatible: np.ndarray


def lip_sides(model_landmarks: np.ndarray, points: np.ndarray, band: float) -> np.ndarray:
    """(P,) int: 1 above / 2 below the lip contact line within ``band``, 0 elsewhere.

    ``model_landmarks`` (68, 3): the identity's Multi-PIE landmarks in the same frame (Y up).
    The line interpolates the inner-lip landmarks 60-67 over x; only the central 80% of the
    mouth width is banded (the corners are left to the normal test).
    """
    upper = model_landmarks[[60, 61, 62, 63, 64]]
    lower = model_landmarks[[60, 67, 66, 65, 64]]
    mid = 0.5 * (upper + lower)
    order = np.argsort(mid[:, 0])
    xs, ys, zs = mid[order, 0], mid[order, 1], mid[order, 2]
    half = 0.5 * (xs[-1] - xs[0])
    cx = 0.5 * (xs[-1] + xs[0])
    x = points[:, 0]
    yl = np.interp(x, xs, ys)
    inside = (np.abs(x - cx) < 0.8 * half) & (np.abs(points[:, 1] - yl) < band) \
        & (points[:, 2] > zs.min() - 3.0)
    side = np.where(points[:, 1] >= yl, 1, 2)
    return np.where(inside, side, 0)


def source_lip_sides(jaw_open: np.ndarray, lower_lip_vertex: int) -> np.ndarray:
    """(N,) int: 2 where ICT's jawOpen moves a vertex more than 35% of the lower lip's motion,
    1 otherwise (upper lip and everything still)."""
    mag = np.linalg.norm(jaw_open, axis=1)
    return np.where(mag > 0.35 * mag[lower_lip_vertex], 2, 1)


def correspond(src_v: np.ndarray, src_f: np.ndarray, src_group: np.ndarray,
               tgt_v: np.ndarray, tgt_f: np.ndarray, *, src_side: np.ndarray | None = None,
               landmarks68: np.ndarray | None = None,
               cfg: TransferConfig = TransferConfig()) -> Correspondence:
    """Part-, normal- and lip-side-consistent closest points of target vertices on the source.

    ``src_group`` (N,) int part group of every source vertex (see ``variants.GROUP_ID``);
    ``src_side`` (N,) lip side (``source_lip_sides``), with ``landmarks68`` (68, 3) of the source.
    """
    from toporig_cli.core.weld import face_components
    from toporig_cli.data.variants import GROUP_ID

    surface = {GROUP_ID["skin"], GROUP_ID["mouth_socket"], GROUP_ID["eye_sockets"]}
    sg = np.where(np.isin(src_group, list(surface)), GROUP_ID["skin"], src_group)
    tri_group = sg[src_f[:, 0]]
    tn = vertex_normals(tgt_v, tgt_f)
    # 1. part label of each target component: majority of its unrestricted closest parts
    f0, _, _, _ = closest_on_surface(src_v, src_f, tgt_v, None, None, k=4)
    comp = face_components(len(tgt_v), tgt_f)
    votes = np.zeros((comp.max() + 1, int(sg.max()) + 1), np.int64)
    np.add.at(votes, (comp, tri_group[f0]), 1)
    tgt_group = votes.argmax(axis=1)[comp]
    # 2. lip side in the band
    tgt_side = np.zeros(len(tgt_v), np.int64)
    tri_side = np.zeros(len(src_f), np.int64)
    if src_side is not None and landmarks68 is not None:
        tgt_side = lip_sides(landmarks68, tgt_v, cfg.lip_band)
        tgt_side[tgt_group != GROUP_ID["skin"]] = 0
        s = src_side[src_f]
        tri_side = np.where((s == 1).all(1), 1, np.where((s == 2).all(1), 2, 0))
    face = np.full(len(tgt_v), -1, np.int64)
    bary = np.zeros((len(tgt_v), 3))
    dist = np.full(len(tgt_v), np.inf)
    compatible = np.zeros(len(tgt_v), bool)
    for g in np.unique(tgt_group):
        for side in (0, 1, 2):
            sel = np.nonzero((tgt_group == g) & (tgt_side == side))[0]
            if len(sel) == 0:
                continue
            allowed = tri_group == g
            if side:
                allowed &= (tri_side == side) | (tri_side == 0)
            if not allowed.any():
                allowed = np.ones(len(src_f), bool)
            fi, bi, di, ci = closest_on_surface(src_v, src_f, tgt_v[sel], tn[sel], allowed,
                                                cfg.candidates, cfg.normal_min,
                                                cfg.normal_penalty)
            face[sel], bary[sel], dist[sel], compatible[sel] = fi, bi, di, ci
    gauss = np.clip((dist - cfg.on_surface) / cfg.blend_width, 0.0, 1.0)
    return Correspondence(face=face, bary=bary, dist=dist, gaussian=gauss, compatible=compatible)


def gaussian_weights(src_v: np.ndarray, src_normals: np.ndarray, tgt_v: np.ndarray,
                     tgt_normals: np.ndarray, dist: np.ndarray,
                     cfg: TransferConfig) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian interpolation weights (App. A) over the nearest source vertices.

    Returns neighbour ids (M, J) and normalised weights (M, J) (rows all zero where no
    normal-compatible source vertex lies within ``max_distance``).
    """
    j = min(cfg.neighbours, len(src_v))
    d, idx = cKDTree(src_v).query(tgt_v, k=j)
    d, idx = d.reshape(len(tgt_v), j), idx.reshape(len(tgt_v), j)
    sigma = np.maximum(dist, cfg.sigma_min)[:, None]
    w = np.exp(-0.5 * (d / sigma) ** 2)
    ok = (np.einsum("mji,mi->mj", src_normals[idx], tgt_normals) >= cfg.normal_min) \
        & (d <= cfg.max_distance)
    w = np.where(ok, w, 0.0)
    s = w.sum(axis=1, keepdims=True)
    return idx, np.where(s > 0, w / np.maximum(s, 1e-300), 0.0)


def eye_masks(src_v: np.ndarray, src_deltas: np.ndarray, names: tuple[str, ...],
              radius: float, support: float = 0.005) -> np.ndarray:
    """(K, N) float mask in [0, 1] on the source vertices: 1 on a control's ICT support
    (|d| > ``support`` x its max), fading to 0 at ``radius`` from it; 1 for controls not in
    ``EYE_MASKED``. Carried to target vertices through the correspondence."""
    out = np.ones((len(names), len(src_v)))
    for k, name in enumerate(names):
        if name not in EYE_MASKED:
            continue
        mag = np.linalg.norm(src_deltas[k], axis=1)
        if mag.max() <= 0:
            out[k] = 0.0
            continue
        inside = mag > support * mag.max()
        d, _ = cKDTree(src_v[inside]).query(src_v, k=1)
        out[k] = 1.0 - np.clip(d / radius, 0.0, 1.0)
    return out


def transfer(src_v: np.ndarray, src_f: np.ndarray, src_deltas: np.ndarray,
             src_group: np.ndarray, tgt_v: np.ndarray, tgt_f: np.ndarray,
             names: tuple[str, ...] = ICT_NAMES, *, src_side: np.ndarray | None = None,
             landmarks68: np.ndarray | None = None,
             cfg: TransferConfig = TransferConfig()) -> tuple[np.ndarray, Correspondence]:
    """Transfer (K, N, 3) source deltas to the target vertices: (K, M, 3) float32."""
    corr = correspond(src_v, src_f, src_group, tgt_v, tgt_f, src_side=src_side,
                      landmarks68=landmarks68, cfg=cfg)
    tri = src_f[corr.face]  # (M, 3)
    out = np.einsum("kmci,mc->kmi", src_deltas[:, tri, :].astype(np.float64), corr.bary)
    blend = corr.gaussian
    if (blend > 0).any():
        sel = np.nonzero(blend > 0)[0]
        idx, w = gaussian_weights(src_v, vertex_normals(src_v, src_f), tgt_v[sel],
                                  vertex_normals(tgt_v, tgt_f)[sel], corr.dist[sel], cfg)
        b = blend[sel][:, None]
        for k in range(len(src_deltas)):  # per control keeps memory at (M, J, 3)
            g = np.einsum("mji,mj->mi", src_deltas[k][idx].astype(np.float64), w)
            out[k, sel] = (1.0 - b) * out[k, sel] + b * g
    far = corr.dist > cfg.max_distance
    out[:, far] = 0.0
    masks = eye_masks(src_v, src_deltas, names, cfg.eye_mask_radius, cfg.eye_support)
    out *= np.einsum("kmc,mc->km", masks[:, tri], corr.bary)[:, :, None]
    return out.astype(np.float32), corr


def barycentric_truth(src_deltas: np.ndarray, src_f: np.ndarray, face: np.ndarray,
                      bary: np.ndarray) -> np.ndarray:
    """(K, M, 3) deltas evaluated exactly at the surface points (face, bary)."""
    return np.einsum("kmci,mc->kmi", src_deltas[:, src_f[face], :].astype(np.float64), bary)


# ---------------------------------------------------------------------------------------------
# The transfer's own error, where the answer is known

def provenance_remesh(src_v: np.ndarray, src_f: np.ndarray, src_group: np.ndarray,
                      separation: np.ndarray, spec) -> tuple[np.ndarray, np.ndarray,
                                                             np.ndarray, np.ndarray]:
    """A remesh of the source whose every vertex has a known source surface point.

    The source is remeshed in a *separated* pose ``src_v + separation`` (N, 3) (mouth open), where
    closest points are unambiguous, and each new vertex is carried back to the neutral through its
    (face, bary). Returns target vertices (M, 3) on the neutral surface, faces (G, 3), and the
    exact source face (M,) and bary (M, 3).
    """
    from toporig_cli.data.remesh import remesh

    posed = src_v + separation
    nv, nf = remesh(posed, src_f, spec)
    corr = correspond(posed, src_f, src_group, nv, nf,
                      cfg=TransferConfig(normal_min=-2.0))  # part-consistent, no normal test
    q0 = np.einsum("mci,mc->mi", src_v[src_f[corr.face]], corr.bary)
    return q0, nf, corr.face, corr.bary
