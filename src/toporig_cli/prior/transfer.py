"""The classical transfer (paper App. A, stages 3-4): the fitted ICT template's expressions
carried onto the target's vertices, with semantic corrections; ``fit_and_transfer`` runs the
whole pipeline (``align_landmarks`` -> ``fit_template`` -> transfer).

Dimension letters: V target vertices, F target faces, N ICT vertices (26,719), R source
vertices, L landmarks, K controls. ICT units are centimetres, Y up, face looking +Z.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from toporig_cli import controls as ctl
from toporig_cli.core.geometry import vertex_normals
from toporig_cli.errors import InputError
from toporig_cli.prior.align import Similarity, align_landmarks
from toporig_cli.prior.fit import FIT_REGION, FitConfig, TemplateAnchors, fit_template
from toporig_cli.prior.seams import (MEDIAPIPE_SEAMS, MULTIPIE_SEAMS, SEAM_DEAD_ZONE, SEAM_RADIUS,
                                     densify, seam_labels)


# --------------------------------------------------------------------------------------------
# Transfer
# --------------------------------------------------------------------------------------------

@dataclass
class TransferConfig:
    """Gaussian transfer settings (ICT centimetres)."""

    k: int = 8
    sigma: float = 0.25
    max_dist: float = 1.5
    min_dot: float = 0.0
    eye_mask_radius: float = 1.5
    """Eyelid controls of one eye do not move target vertices within this distance of the
    other eye's seam."""


def transfer_deltas(target: np.ndarray, target_normals: np.ndarray, target_labels: np.ndarray,
                    source: np.ndarray, source_normals: np.ndarray, source_labels: np.ndarray,
                    deltas: np.ndarray, config: TransferConfig = TransferConfig(),
                    target_groups: np.ndarray | None = None,
                    source_groups: np.ndarray | None = None) -> np.ndarray:
    """Gaussian interpolation of ``deltas`` (K, R, 3) on ``source`` (R, 3) onto ``target``
    (V, 3): weights exp(-d^2 / 2 sigma^2) over the k nearest compatible source vertices within
    ``max_dist`` (same group, side labels equal or 0, normals agreeing); zero where none is.
    Groups (V,) / (R,) int default to one group. Returns (K, V, 3) float32.
    """
    tg = np.zeros(len(target), np.int64) if target_groups is None else target_groups
    sg = np.zeros(len(source), np.int64) if source_groups is None else source_groups
    wsum = np.zeros((len(target), config.k))
    idx = np.zeros((len(target), config.k), np.int64)
    for grp in np.unique(tg):
        for lab in np.unique(target_labels[tg == grp]):
            sel = np.flatnonzero((tg == grp) & (target_labels == lab))
            cand = np.flatnonzero((sg == grp) & ((source_labels == lab) | (source_labels == 0)
                                                 | (lab == 0)))
            if len(cand) == 0:
                continue
            kk = min(config.k, len(cand))
            d, j = cKDTree(source[cand]).query(target[sel], k=kk)
            d, j = d.reshape(len(sel), kk), cand[j.reshape(len(sel), kk)]
            dots = np.einsum("qkc,qc->qk", source_normals[j], target_normals[sel])
            # Relative to the nearest distance, so points off the surface still interpolate.
            w = np.exp(-0.5 * (d ** 2 - d[:, :1] ** 2) / config.sigma ** 2)
            w *= (dots > config.min_dot) & (d <= config.max_dist)
            wsum[sel, :kk], idx[sel, :kk] = w, j
    norm = wsum.sum(1, keepdims=True)
    wsum = np.where(norm > 0, wsum / np.maximum(norm, 1e-12), 0.0)
    out = np.einsum("vk,nvkc->nvc", wsum, deltas[:, idx, :])
    return out.astype(np.float32)


def mesh_components(faces: np.ndarray, n: int) -> np.ndarray:
    """(n,) int64 connected-component label of each vertex of triangles (F, 3)."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]]])
    adj = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    return connected_components(adj, directed=False)[1].astype(np.int64)


def component_groups(target: np.ndarray, components: np.ndarray, source: np.ndarray,
                     source_groups: np.ndarray) -> np.ndarray:
    """Give each target component (V,) the source group (R,) most of its vertices are nearest
    to, so a whole eyeball draws only from the template's eyeballs. Returns (V,) int64."""
    _, j = cKDTree(source).query(target)
    near = source_groups[j]
    ng = int(source_groups.max()) + 1
    votes = np.zeros((int(components.max()) + 1, ng))
    np.add.at(votes, (components, near), 1.0)
    return votes.argmax(1)[components]


# --------------------------------------------------------------------------------------------
# Public entry point
# --------------------------------------------------------------------------------------------

@dataclass
class TransferResult:
    """deltas: (K, V, 3) float32 in the target's units and frame, one per ``names`` entry.
    fitted_ict: (N, 3) float64 fitted ICT neutral in the target's frame (unfitted parts follow
    the similarity only). to_ict: the target -> ICT similarity. timings: seconds per stage."""

    deltas: np.ndarray
    names: tuple[str, ...]
    fitted_ict: np.ndarray
    to_ict: Similarity
    landmark_inliers: np.ndarray
    timings: dict[str, float] = field(default_factory=dict)


def _seams_for(count: int) -> dict:
    if count == 478:
        return MEDIAPIPE_SEAMS
    if count == 68:
        return MULTIPIE_SEAMS
    return {}


def _eye_mask(target_ict: np.ndarray, landmarks: np.ndarray, seams: dict,
              names: Sequence[str], ict_neutral: np.ndarray, ict_deltas: np.ndarray,
              radius: float) -> np.ndarray:
    """(K, V) float mask: an eyelid control (``eye*`` but not gaze) may not move the *other*
    eye: 0 within ``radius`` of the other eye's seam, rising to 1 at 1.5 ``radius``. Which
    eye a control moves is where its ICT delta peaks. (A mask around the control's own eye
    cut real cheek and brow motion of eyeSquint/eyeBlink in our measurements.)"""
    mask = np.ones((len(names), len(target_ict)))
    curves = {}
    for k, (upper, lower) in seams.items():
        if not k.startswith("eye"):
            continue
        mid = 0.5 * (landmarks[list(upper)] + landmarks[list(lower)])
        if np.isfinite(mid).all():
            curves[k] = densify(mid)
    if len(curves) < 2:
        return mask
    dist = {k: cKDTree(c).query(target_ict)[0] for k, c in curves.items()}
    for c, name in enumerate(names):
        if not name.startswith("eye") or name.startswith("eyeLook"):
            continue
        peak = ict_neutral[np.argmax(np.linalg.norm(ict_deltas[c], axis=1))]
        own = min(curves, key=lambda k: np.linalg.norm(curves[k] - peak, axis=1).min())
        for other in curves:
            if other != own:
                mask[c] *= np.clip((dist[other] - radius) / (0.5 * radius), 0.0, 1.0)
    return mask


def _carry_part(neutral: np.ndarray, fitted: np.ndarray, part: np.ndarray,
                sigma: float = 1.5, split: bool = False) -> np.ndarray:
    """Carry an unfitted ICT part (vertex ids (E,), e.g. the teeth) along with the fitted
    region: it translates by the Gaussian-weighted region displacement at its centre; with
    ``split`` each side (sign of x: each eyeball) moves on its own. Returns (E, 3)."""
    disp = fitted - neutral[: len(fitted)]
    out = neutral[part].copy()
    sides = (neutral[part, 0] < 0, neutral[part, 0] >= 0) if split else \
        (np.ones(len(part), bool),)
    for side in sides:
        if not side.any():
            continue
        c = neutral[part[side]].mean(0)
        g = np.exp(-0.5 * ((neutral[: len(fitted)] - c) ** 2).sum(1) / sigma ** 2)
        out[side] += (g @ disp) / max(g.sum(), 1e-12)
    return out


CARRIED_PARTS = (("eyeballs", (21451, 24590)), ("teeth", (17039, 21450)),
                 ("gums_tongue", (14062, 17038)))
"""Unfitted ICT parts that ride along with the fit and serve as transfer sources, one source
group each, so a target's own eyeballs or teeth take ICT's eyeball or teeth motion."""
INNER_SKIN: tuple[tuple[str, tuple[int, int]], ...] = (("mouth_socket", (11248, 13293)),
                                                        ("eye_sockets", (13294, 14061)))
"""ICT's skin inside the lips and lids (inclusive ranges): skin sources of the transfer (carried
with the fit like the parts above) and skin of the prior's template. A head with a mouth bag
or eye sockets takes their motion from them; without them, an eye socket's blink came from
the outer lid, at half its size."""


def fit_and_transfer(target_vertices: np.ndarray, target_faces: np.ndarray,
                     target_landmarks: Any, ict: Any,
                     controls: Sequence[str] = ctl.LEARNED, *,
                     template_anchors: TemplateAnchors,
                     fit_config: FitConfig = FitConfig(),
                     transfer_config: TransferConfig = TransferConfig(),
                     trim_percentile: float = 80.0) -> TransferResult:
    """Rig a neutral target mesh with ICT's expressions (paper App. A).

    Args:
        target_vertices: (V, 3) welded target vertices, any units and rigid pose.
        target_faces: (F, 3) int triangles.
        target_landmarks: a ``LandmarkSet`` or (L, 3) points (NaN where missing) that
            correspond to ``template_anchors``.
        ict: an ``ICTModel`` (neutral (N, 3) cm, triangles, expressions (53, N, 3)).
        controls: ICT names of the controls to transfer, in output order.
        template_anchors: the same L landmarks on the ICT neutral (for MediaPipe-478 points:
            ``data.anchors.ict_landmark_anchors``).
    Returns:
        TransferResult with deltas (K, V, 3) float32 in the target's units and frame.
    Raises:
        InputError: bad shapes or control names; LandmarkError: too few landmarks.
    """
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    verts = np.asarray(target_vertices, np.float64)
    faces = np.asarray(target_faces, np.int64)
    if verts.ndim != 2 or verts.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise InputError(f"target must be (V, 3) vertices and (F, 3) faces, got {verts.shape} "
                         f"and {faces.shape}")
    pts = np.asarray(getattr(target_landmarks, "points", target_landmarks), np.float64)
    if pts.shape != (len(template_anchors.ids), 3):
        raise InputError(f"target landmarks have shape {pts.shape}, expected "
                         f"({len(template_anchors.ids)}, 3) to match the template")
    names = tuple(controls)
    unknown = [n for n in names if n not in ctl.ICT_NAMES]
    if unknown:
        raise InputError(f"unknown controls: {', '.join(unknown)}")
    seams = _seams_for(len(pts))

    lo, hi = FIT_REGION
    neutral = np.asarray(ict.neutral, np.float64)
    tris = np.asarray(ict.triangles, np.int64)
    tri = tris[(tris <= hi).all(1)]
    tmpl = neutral[: hi + 1]

    # 1. similarity: target -> ICT frame (all valid landmarks, trimmed).
    tmpl_lm = template_anchors.evaluate(neutral)
    to_ict, inliers = align_landmarks(pts, tmpl_lm, trim_percentile)
    tv = to_ict.apply(verts)
    tlm = to_ict.apply(pts)
    timings["align"] = time.perf_counter() - t0

    # 2. non-rigid fit (+ refinement) of the face/head region; landmarks off it (eye contour
    # hits on the eyeballs) only place seams.
    t1 = time.perf_counter()
    # The alignment's trimming also drops landmarks where the identity differs most from ICT's
    # (which the non-rigid fit needs); the fit only drops gross outliers.
    on_region = (template_anchors.ids <= hi).all(1)
    resid = np.linalg.norm(tlm - tmpl_lm, axis=1)
    ok = np.isfinite(resid)
    fit_use = ok & on_region
    if ok.any():
        fit_use &= np.where(ok, resid, np.inf) <= fit_config.landmark_outlier * np.median(
            resid[ok])
    fitted = fit_template(tmpl, tri, template_anchors, tmpl_lm, tv, faces, tlm, fit_use,
                          seams, fit_config)
    timings["fit"] = time.perf_counter() - t1

    # 3. blendshape-preserving identity deformation: the fitted neutral keeps ICT's deltas.
    t2 = time.perf_counter()
    kidx = [ctl.ICT_NAMES.index(n) for n in names]
    expr = np.asarray(ict.expressions, np.float32)[kidx]
    full = neutral.copy()
    full[: hi + 1] = fitted
    src_ids, src_nrm, src_group = [np.arange(hi + 1)], [vertex_normals(full, tri)[: hi + 1]], \
        [np.zeros(hi + 1, np.int64)]
    for g, (part, default) in enumerate(CARRIED_PARTS, start=1):
        ids = np.arange(*ict_range(ict, part, default))
        eyes = part == "eyeballs"
        full[ids] = _carry_part(neutral, fitted, ids, 1.5 if eyes else 3.0, split=eyes)
        src_ids.append(ids)
        src_nrm.append(vertex_normals(full, tris[np.isin(tris, ids).all(1)])[ids])
        src_group.append(np.full(len(ids), g, np.int64))
    for part, default in INNER_SKIN:
        ids = np.arange(*ict_range(ict, part, default))
        full[ids] = _carry_part(neutral, fitted, ids, 1.5, split=part == "eye_sockets")
        src_ids.append(ids)
        src_nrm.append(vertex_normals(full, tris[np.isin(tris, ids).all(1)])[ids])
        src_group.append(np.zeros(len(ids), np.int64))
    src_ids, src_nrm = np.concatenate(src_ids), np.concatenate(src_nrm)
    src_group = np.concatenate(src_group)
    src = full[src_ids]

    # 4. transfer to the target topology + semantic corrections: a target component that lies
    # mostly on ICT's eyeballs (teeth, gums) draws only from them, lip/lid sides never mix,
    # eyelid controls never move the other eye.
    up = np.array([0.0, 1.0, 0.0])
    fit_lm = template_anchors.evaluate(full)
    src_lab = seam_labels(src, fit_lm, up, seams, SEAM_RADIUS, SEAM_DEAD_ZONE)
    src_lab[src_group > 0] = 0
    tgt_group = component_groups(tv, mesh_components(faces, len(tv)), src, src_group)
    tgt_lab = seam_labels(tv, tlm, up, seams, SEAM_RADIUS, SEAM_DEAD_ZONE)
    tgt_lab[tgt_group > 0] = 0
    out = transfer_deltas(tv, vertex_normals(tv, faces), tgt_lab, src, src_nrm, src_lab,
                          expr[:, src_ids], transfer_config, tgt_group, src_group)
    out *= _eye_mask(tv, tlm, seams, names, neutral, expr,
                     transfer_config.eye_mask_radius)[..., None].astype(np.float32)
    back = to_ict.inverse()
    out = back.apply_vectors(out).astype(np.float32)
    timings["transfer"] = time.perf_counter() - t2
    timings["total"] = time.perf_counter() - t0
    return TransferResult(out, names, back.apply(full), to_ict, inliers, timings)


def ict_range(ict: Any, name: str, default: tuple[int, int]) -> tuple[int, int]:
    """Half-open [start, end + 1) of a named ICT range."""
    lo, hi = getattr(ict, "ranges", {}).get(name, default)
    return lo, hi + 1

