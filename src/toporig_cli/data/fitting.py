"""The classical fit-and-transfer pipeline (paper App. A): ICT template -> any target topology.

Stages, each a plain function:
  1. ``align_landmarks``: similarity (Umeyama) from target landmarks to the ICT template's,
     re-estimated after dropping the worst residuals (percentile trimming).
  2. ``fit_template``: non-rigid fit of the ICT face+head region (vertices 0-11247; eyeballs,
     teeth, mouth socket and lashes are never fitted) to the aligned target surface, as a few
     sparse linear solves of
        w_surf |v - NN(v)|^2 + w_rev |v_NN(s) - s|^2 + w_lm |B v - p|^2 + w_prop |v - (v + D)|^2
        + lam |L (v - v0)|^2
        + w_border |v_b - NN_border(v_b)|^2
     (L: uniform one-ring Laplacian, B: landmark anchors, D: landmark residuals spread with a
     spatially decaying Gaussian, v_b: template border vertices at the mouth/eye openings),
     with a stiffness schedule; the last solves use a denser target sampling (refinement).
     Correspondences are trimmed (percentile and max distance) and must agree in normal.
  3. Blendshape-preserving identity deformation: the fitted neutral carries ICT's expression
     deltas unchanged (v^k = v^0 + Delta + delta^k, so deltas are ICT's own).
  4. ``transfer_deltas``: Gaussian-weighted interpolation (sigma, K nearest, max distance) of
     the fitted ICT deltas onto the target's vertices, with semantic corrections: ICT's
     eyeballs, teeth and gums ride along with the fit, and a target component lying mostly on
     one of them (its own eyeballs or teeth) draws only from it; eyelid controls of one eye
     never move the other eye.

Closely separated surfaces (upper/lower lip, upper/lower eyelid) never exchange
correspondences: every point near a lip or eye seam gets a side label (above or below the seam
curve through the landmark midpoints, along the head's up axis), and correspondence and
transfer only link compatible labels; surface normals must also agree.

Dimension letters: V target vertices, F target faces, N ICT vertices (26,719), R fitted region
vertices, L landmarks, K controls. ICT units are centimetres, Y up, face looking +Z.
"""

from __future__ import annotations

import hashlib
import logging
import os
import tempfile
import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from toporig_cli import controls as ctl
from toporig_cli.errors import InputError, LandmarkError
from toporig_cli.features.geometry import vertex_normals

log = logging.getLogger(__name__)

FIT_REGION = (0, 11247)
"""ICT vertex ids (inclusive) that are fitted: face 0-9408 plus head and neck 9409-11247."""

# Seams between closely separated surfaces, as (upper contour, lower contour) landmark ids of
# equal length; both end at the corners. MediaPipe 478 ids, then Multi-PIE 68 ids.
MEDIAPIPE_SEAMS: dict[str, tuple[tuple[int, ...], tuple[int, ...]]] = {
    "lips": ((78, 191, 80, 81, 82, 13, 312, 311, 310, 415, 308),
             (78, 95, 88, 178, 87, 14, 317, 402, 318, 324, 308)),
    "eye_a": ((33, 246, 161, 160, 159, 158, 157, 173, 133),
              (33, 7, 163, 144, 145, 153, 154, 155, 133)),
    "eye_b": ((263, 466, 388, 387, 386, 385, 384, 398, 362),
              (263, 249, 390, 373, 374, 380, 381, 382, 362)),
}
MULTIPIE_SEAMS: dict[str, tuple[tuple[int, ...], tuple[int, ...]]] = {
    "lips": ((60, 61, 62, 63, 64), (60, 67, 66, 65, 64)),
    "eye_a": ((36, 37, 38, 39), (36, 41, 40, 39)),
    "eye_b": ((42, 43, 44, 45), (42, 47, 46, 45)),
}
SEAM_RADIUS = {"lips": 2.2, "eye_a": 1.6, "eye_b": 1.6}
"""How far (ICT cm) from a seam curve points get a side label."""
SEAM_DEAD_ZONE = {"lips": 0.3, "eye_a": 0.1, "eye_b": 0.1}
"""Points closer than this (ICT cm, along up) to the seam stay unlabelled: there the side is
decided by normals alone (the lips' contact surfaces lie on both sides of the landmark seam)."""


# --------------------------------------------------------------------------------------------
# Similarity alignment
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Similarity:
    """x -> scale * x @ rotation.T + translation.  rotation (3, 3), translation (3,)."""

    scale: float
    rotation: np.ndarray
    translation: np.ndarray

    def apply(self, x: np.ndarray) -> np.ndarray:
        """Points (..., 3) -> (..., 3)."""
        return self.scale * x @ self.rotation.T + self.translation

    def apply_vectors(self, d: np.ndarray) -> np.ndarray:
        """Displacements (..., 3) -> (..., 3) (no translation)."""
        return self.scale * d @ self.rotation.T

    def inverse(self) -> "Similarity":
        return Similarity(1.0 / self.scale, self.rotation.T,
                          -(self.translation @ self.rotation) / self.scale)


def umeyama(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None) -> Similarity:
    """Least-squares similarity with dst ~ s * src @ R.T + t.  src, dst (L, 3); weights (L,)."""
    w = np.ones(len(src)) if weights is None else np.asarray(weights, np.float64)
    w = w / w.sum()
    mu_s, mu_d = w @ src, w @ dst
    xs, xd = src - mu_s, dst - mu_d
    cov = (xd * w[:, None]).T @ xs
    u, sig, vt = np.linalg.svd(cov)
    d = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        d[2] = -1.0
    rot = (u * d) @ vt
    var_s = float(w @ (xs ** 2).sum(1))
    scale = float((sig * d).sum() / var_s) if var_s > 0 else 1.0
    return Similarity(scale, rot, mu_d - scale * mu_s @ rot.T)


def align_landmarks(src: np.ndarray, dst: np.ndarray, trim_percentile: float = 80.0,
                    rounds: int = 2) -> tuple[Similarity, np.ndarray]:
    """Similarity taking landmarks ``src`` (L, 3) onto ``dst`` (L, 3), robust to bad pairs.

    Fits on all finite pairs, then ``rounds`` times keeps the pairs whose residual is at most
    the ``trim_percentile``-th percentile and re-fits. Returns the transform and the (L,) bool
    inlier mask of the last fit.
    """
    ok = np.isfinite(src).all(1) & np.isfinite(dst).all(1)
    if ok.sum() < 4:
        raise LandmarkError(f"need at least 4 valid landmark pairs to align, found {ok.sum()}")
    keep = ok.copy()
    tf = umeyama(src[keep], dst[keep])
    for _ in range(rounds):
        res = np.full(len(src), np.inf)
        res[ok] = np.linalg.norm(tf.apply(src[ok]) - dst[ok], axis=1)
        thr = np.percentile(res[ok], trim_percentile)
        keep = ok & (res <= thr)
        if keep.sum() < 4:
            break
        tf = umeyama(src[keep], dst[keep])
    return tf, keep


# --------------------------------------------------------------------------------------------
# Geometry helpers
# --------------------------------------------------------------------------------------------

def uniform_laplacian(faces: np.ndarray, n: int) -> sp.csr_matrix:
    """(n, n) one-ring operator L = I - D^-1 A, so (L d)_i = d_i - mean_{j in N(i)} d_j."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.concatenate([e, e[:, ::-1]])
    adj = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    adj.data[:] = 1.0
    deg = np.asarray(adj.sum(1)).ravel()
    inv = np.where(deg > 0, 1.0 / np.maximum(deg, 1), 0.0)
    return (sp.identity(n, format="csr") - sp.diags(inv) @ adj).tocsr()


def sample_surface(vertices: np.ndarray, faces: np.ndarray, count: int,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Area-uniform samples of a triangle mesh: points (S, 3) and unit face normals (S, 3).

    Every vertex is included too, so coarse meshes keep their corners.
    """
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    fn = np.cross(b - a, c - a)
    area = np.linalg.norm(fn, axis=1)
    good = area > 0
    fid = rng.choice(np.flatnonzero(good), size=count, p=area[good] / area[good].sum())
    r1, r2 = rng.random(count), rng.random(count)
    flip = r1 + r2 > 1
    r1[flip], r2[flip] = 1 - r1[flip], 1 - r2[flip]
    pts = a[fid] + r1[:, None] * (b[fid] - a[fid]) + r2[:, None] * (c[fid] - a[fid])
    nrm = fn[fid] / area[fid, None]
    vn = vertex_normals(vertices, faces)
    used = np.unique(faces)
    return np.concatenate([pts, vertices[used]]), np.concatenate([nrm, vn[used]])


def _densify(poly: np.ndarray, steps: int = 6) -> np.ndarray:
    """Polyline (P, 3) -> points every 1/steps of each segment ((P-1)*steps+1, 3)."""
    t = np.linspace(0, 1, steps, endpoint=False)[None, :, None]
    seg = poly[:-1, None] + t * (poly[1:, None] - poly[:-1, None])
    return np.concatenate([seg.reshape(-1, 3), poly[-1:]])


def seam_labels(points: np.ndarray, landmarks: np.ndarray, up: np.ndarray,
                seams: dict[str, tuple[Sequence[int], Sequence[int]]],
                radius: dict[str, float] | float,
                dead_zone: dict[str, float] | float = 0.0) -> np.ndarray:
    """Side labels (P,) int64 of ``points`` (P, 3) around each seam: 2*s+1 above, 2*s+2 below
    seam s (its curve runs through the midpoints of paired upper/lower ``landmarks`` (L, 3)),
    0 when farther than ``radius`` from every seam or within ``dead_zone`` of it along ``up``.
    """
    labels = np.zeros(len(points), np.int64)
    best = np.full(len(points), np.inf)
    for s, (name, (upper, lower)) in enumerate(seams.items()):
        mid = 0.5 * (landmarks[list(upper)] + landmarks[list(lower)])
        if not np.isfinite(mid).all():
            continue
        curve = _densify(mid)
        dist, idx = cKDTree(curve).query(points)
        r = radius[name] if isinstance(radius, dict) else radius
        height = (points - curve[idx]) @ up
        take = (dist < r) & (dist < best)
        best[take] = dist[take]
        lab = np.where(height > 0, 2 * s + 1, 2 * s + 2)
        dz = dead_zone[name] if isinstance(dead_zone, dict) else dead_zone
        lab[np.abs(height) <= dz] = 0
        labels[take] = lab[take]
    return labels


def near_seams(points: np.ndarray, landmarks: np.ndarray,
               seams: dict[str, tuple[Sequence[int], Sequence[int]]],
               radius: dict[str, float]) -> np.ndarray:
    """(P,) bool: points within ``radius`` of any seam curve (see ``seam_labels``)."""
    near = np.zeros(len(points), bool)
    for name, (upper, lower) in seams.items():
        mid = 0.5 * (landmarks[list(upper)] + landmarks[list(lower)])
        if np.isfinite(mid).all():
            near |= cKDTree(_densify(mid)).query(points)[0] < radius[name]
    return near


def boundary_edges(faces: np.ndarray) -> np.ndarray:
    """(B, 2) int64 edges used by exactly one triangle of (F, 3)."""
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    uniq, count = np.unique(e, axis=0, return_counts=True)
    return uniq[count == 1]


def sample_boundary(vertices: np.ndarray, faces: np.ndarray, per_edge: int = 4
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Points along boundary edges ((B * per_edge, 3)) and the vertex normals interpolated
    there (unit, same shape)."""
    be = boundary_edges(faces)
    if len(be) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    vn = vertex_normals(vertices, faces)
    t = (np.arange(per_edge) / per_edge)[None, :, None]
    pts = vertices[be[:, :1]] * (1 - t) + vertices[be[:, 1:]] * t
    nrm = vn[be[:, :1]] * (1 - t) + vn[be[:, 1:]] * t
    nrm = nrm.reshape(-1, 3)
    return pts.reshape(-1, 3), nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True),
                                                1e-12)


def compatible_query(query: np.ndarray, query_normals: np.ndarray, query_labels: np.ndarray,
                     points: np.ndarray, normals: np.ndarray, labels: np.ndarray, k: int = 8,
                     min_dot: float = 0.3, trees: dict | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Nearest of ``points`` (S, 3) to each ``query`` (Q, 3) among those with a compatible
    side label (equal, or either 0) and normal dot > ``min_dot``, out of the k nearest.

    Returns (Q,) int64 indices (-1 where none qualifies) and (Q,) distances (inf there).
    ``trees`` caches the per-label KD-trees between calls on the same ``points``.
    """
    trees = {} if trees is None else trees
    out_i = np.full(len(query), -1, np.int64)
    out_d = np.full(len(query), np.inf)
    for lab in np.unique(query_labels):
        sel = np.flatnonzero(query_labels == lab)
        if lab not in trees:
            cand = np.flatnonzero((labels == lab) | (labels == 0) | (lab == 0))
            trees[lab] = (cKDTree(points[cand]), cand)
        tree, cand = trees[lab]
        kk = min(k, len(cand))
        d, j = tree.query(query[sel], k=kk)
        d, j = d.reshape(len(sel), kk), cand[j.reshape(len(sel), kk)]
        ok = np.einsum("qkc,qc->qk", normals[j], query_normals[sel]) > min_dot
        first = np.argmax(ok, axis=1)
        has = ok[np.arange(len(sel)), first]
        out_i[sel[has]] = j[has, first[has]]
        out_d[sel[has]] = d[has, first[has]]
    return out_i, out_d


# --------------------------------------------------------------------------------------------
# Non-rigid fitting
# --------------------------------------------------------------------------------------------

@dataclass
class FitConfig:
    """Weights and schedule of ``fit_template`` (lengths in ICT centimetres)."""

    stiffness: tuple[float, ...] = (100.0, 30.0, 10.0, 3.0, 1.0)
    """Smoothing weight lam of each solve (one correspondence update per entry)."""
    refine_from: int = 3
    """Solves from this index on use the dense refinement sampling."""
    samples: int = 120_000
    refine_samples: int = 250_000
    w_surf: float = 1.0
    w_rev: float = 0.3
    rev_samples: int = 40_000
    w_lm: float = 0.5
    w_prop: float = 0.5
    """Weight of the spread landmark residual; multiplied by ``prop_decay`` every solve."""
    landmark_outlier: float = 3.0
    """Landmarks whose residual after alignment exceeds this multiple of the median are not
    used by the fit."""
    prop_decay: float = 0.5
    prop_sigma: float = 1.5
    w_boundary: float = 5.0
    """Weight pulling template mesh borders near the lip/eye seams (mouth and eye openings) to
    the target's borders there, when the target has any."""
    boundary_max_dist: float = 0.6
    trim_percentile: float = 95.0
    max_dist: float = 3.0
    min_dot: float = 0.3
    seed: int = 0


@dataclass
class TemplateAnchors:
    """Landmarks on the ICT template as sparse vertex combinations: ids (L, 3) int64 vertex
    ids, weights (L, 3) float64 (barycentrics; one-hot for vertex landmarks)."""

    ids: np.ndarray
    weights: np.ndarray

    @classmethod
    def from_vertices(cls, ids: np.ndarray) -> "TemplateAnchors":
        ids = np.asarray(ids, np.int64)
        return cls(np.repeat(ids[:, None], 3, 1), np.tile([1.0, 0.0, 0.0], (len(ids), 1)))

    @classmethod
    def from_faces(cls, triangles: np.ndarray, face: np.ndarray, bary: np.ndarray
                   ) -> "TemplateAnchors":
        ok = face >= 0
        ids = triangles[np.where(ok, face, 0)]
        return cls(ids, np.where(ok[:, None], bary, np.nan))

    def evaluate(self, vertices: np.ndarray) -> np.ndarray:
        """(N, 3) -> (L, 3) landmark positions (NaN where the anchor is missing)."""
        return np.einsum("lkc,lk->lc", vertices[self.ids], self.weights)


def fit_template(template: np.ndarray, tri: np.ndarray, anchors: TemplateAnchors,
                 template_landmarks: np.ndarray, target_vertices: np.ndarray,
                 target_faces: np.ndarray, target_landmarks: np.ndarray,
                 landmark_mask: np.ndarray, seams: dict, config: FitConfig = FitConfig()
                 ) -> np.ndarray:
    """Non-rigidly fit the region mesh ``template`` (R, 3) / ``tri`` to the target surface
    (already in the template's frame). Returns fitted vertices (R, 3) float64.

    anchors: landmarks as combinations of region vertices (used where ``landmark_mask``);
    template_landmarks (L, 3) and target_landmarks (L, 3): landmark points on the template
    and the aligned target, which place the seams (``MEDIAPIPE_SEAMS``) for side labels.
    """
    rng = np.random.default_rng(config.seed)
    n = len(template)
    up = np.array([0.0, 1.0, 0.0])
    lap = uniform_laplacian(tri, n)
    ltl = (lap.T @ lap).tocsr()
    use = landmark_mask & np.isfinite(target_landmarks).all(1) & np.isfinite(
        anchors.weights).all(1)
    lm_ids, lm_w, lm_p = anchors.ids[use], anchors.weights[use], target_landmarks[use]
    rows = np.repeat(np.arange(len(lm_ids)), 3)
    bmat = sp.csr_matrix((lm_w.ravel(), (rows, lm_ids.ravel())), shape=(len(lm_ids), n))
    btb = (bmat.T @ bmat).tocsr() * config.w_lm
    btp = bmat.T @ lm_p * config.w_lm

    # Side labels are fixed: from template landmarks on the template, target ones on target.
    tmpl_lab = seam_labels(template, template_landmarks, up, seams, SEAM_RADIUS,
                           SEAM_DEAD_ZONE)
    samp = {}
    for key, count in (("coarse", config.samples), ("dense", config.refine_samples)):
        pts, nrm = sample_surface(target_vertices, target_faces, count, rng)
        lab = seam_labels(pts, target_landmarks, up, seams, SEAM_RADIUS, SEAM_DEAD_ZONE)
        pick = rng.choice(len(pts), min(config.rev_samples, len(pts)), replace=False)
        samp[key] = (pts, nrm, lab, {}, pick)

    # Opening borders (mouth, eyes): template border vertices near seams <-> target border.
    tb = np.unique(boundary_edges(tri))
    tb = tb[near_seams(template[tb], template_landmarks, seams, SEAM_RADIUS)]
    bpts, bnrm = sample_boundary(target_vertices, target_faces)
    keep_b = near_seams(bpts, target_landmarks, seams, SEAM_RADIUS) if len(bpts) else \
        np.zeros(0, bool)
    bpts, bnrm = bpts[keep_b], bnrm[keep_b]
    btree = cKDTree(bpts) if len(bpts) and len(tb) and config.w_boundary > 0 else None

    v = template.copy()
    w_prop = config.w_prop
    for it, lam in enumerate(config.stiffness):
        pts, nrm, lab, trees, pick = samp["dense" if it >= config.refine_from else "coarse"]
        vn = vertex_normals(v, tri)
        # Forward: each template vertex -> nearest compatible target sample, point-to-plane.
        j, dist = compatible_query(v, vn, tmpl_lab, pts, nrm, lab, min_dot=config.min_dot,
                                   trees=trees)
        ok = j >= 0
        thr = min(np.percentile(dist[ok], config.trim_percentile), config.max_dist) \
            if ok.any() else 0.0
        ok &= dist <= thr
        jj = np.where(ok, j, 0)
        off = np.einsum("rc,rc->r", v - pts[jj], nrm[jj])
        corr = v - off[:, None] * nrm[jj]
        w = np.where(ok, config.w_surf, 0.0)
        diag = w.copy()
        rhs = w[:, None] * corr
        # Reverse: target samples -> nearest compatible template vertex, lower weight.
        rp, rn, rl = pts[pick], nrm[pick], lab[pick]
        i, rdist = compatible_query(rp, rn, rl, v, vn, tmpl_lab, min_dot=config.min_dot)
        rok = i >= 0
        if rok.any():
            rthr = min(np.percentile(rdist[rok], config.trim_percentile), config.max_dist)
            rok &= rdist <= rthr
            diag += config.w_rev * np.bincount(i[rok], minlength=n)
            for c in range(3):
                rhs[:, c] += config.w_rev * np.bincount(i[rok], rp[rok, c], minlength=n)
        if btree is not None:
            bd, bj = btree.query(v[tb], k=4)
            bok = np.einsum("bkc,bc->bk", bnrm[bj], vn[tb]) > config.min_dot
            bok &= bd <= config.boundary_max_dist
            first = np.argmax(bok, axis=1)
            has = bok[np.arange(len(tb)), first]
            hit = bj[np.arange(len(tb)), first][has]
            diag[tb[has]] += config.w_boundary
            rhs[tb[has]] += config.w_boundary * bpts[hit]
        # Landmarks: exact anchors plus their residual spread with a decaying Gaussian.
        if w_prop > 0 and len(lm_ids):
            resid = lm_p - np.einsum("lkc,lk->lc", v[lm_ids], lm_w)
            src = np.einsum("lkc,lk->lc", template[lm_ids], lm_w)
            d2 = ((template[:, None, :] - src[None]) ** 2).sum(-1)
            g = np.exp(-0.5 * d2 / config.prop_sigma ** 2)
            gs = g.sum(1)
            field_ = (g @ resid) / np.maximum(gs, 1e-9)[:, None]
            wp = w_prop * np.minimum(gs, 1.0)
            diag += wp
            rhs += wp[:, None] * (v + field_)
            w_prop *= config.prop_decay
        a = sp.diags(diag) + lam * ltl + btb
        b = rhs + lam * (ltl @ template) + btp
        v = _solve(a.tocsc(), b)
    return v


def _solve(a: sp.csc_matrix, b: np.ndarray) -> np.ndarray:
    """Solve the SPD system a x = b for (R, 3) right-hand sides (sparse LU, COLAMD order)."""
    return spla.splu(a, permc_spec="COLAMD").solve(np.ascontiguousarray(b))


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
            curves[k] = _densify(mid)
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


def fit_and_transfer(target_vertices: np.ndarray, target_faces: np.ndarray,
                     target_landmarks: Any, ict: Any,
                     controls: Sequence[str] = ctl.LEARNED,
                     template_anchors: TemplateAnchors | None = None,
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
        template_anchors: the same L landmarks on the ICT neutral; default: the cached
            MediaPipe-478 embedding of the ICT neutral (``ict_landmark_anchors``).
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
    if template_anchors is None:
        template_anchors = ict_landmark_anchors(ict)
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
        ids = np.arange(*_range(ict, part, default))
        eyes = part == "eyeballs"
        full[ids] = _carry_part(neutral, fitted, ids, 1.5 if eyes else 3.0, split=eyes)
        src_ids.append(ids)
        src_nrm.append(vertex_normals(full, tris[np.isin(tris, ids).all(1)])[ids])
        src_group.append(np.full(len(ids), g, np.int64))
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


def _range(ict: Any, name: str, default: tuple[int, int]) -> tuple[int, int]:
    """Half-open [start, end + 1) of a named ICT range."""
    lo, hi = getattr(ict, "ranges", {}).get(name, default)
    return lo, hi + 1


ANCHOR_VERSION = "toporig-ict-landmarks/1"
IRIS = np.arange(468, 478)


def ict_landmark_anchors(ict: Any, cache: bool = True) -> TemplateAnchors:
    """The ICT neutral's MediaPipe-478 landmark embedding: ``detect_landmarks`` run once on the
    face/head region plus eyeballs (as a user's head would be), cached under the ICT cache.

    Iris points are dropped (NaN anchors): they are synthesized by the detector.
    """
    from toporig_cli.data.ict import cache_root
    from toporig_cli.landmarks import detect_landmarks

    neutral = np.asarray(ict.neutral, np.float64)
    tris = np.asarray(ict.triangles, np.int64)
    eyes = _range(ict, "eyeballs", (21451, 24590))
    keep = np.flatnonzero((tris <= FIT_REGION[1]).all(1)
                          | ((tris >= eyes[0]) & (tris < eyes[1])).all(1))
    h = hashlib.sha1(ANCHOR_VERSION.encode())
    for a in (neutral, tris[keep]):
        h.update(str((a.dtype, a.shape)).encode())
        h.update(np.ascontiguousarray(a).tobytes())
    path = cache_root() / "ict-cache" / f"ict-landmarks-{h.hexdigest()[:16]}.npz"
    if cache and path.is_file():
        try:
            with np.load(path, allow_pickle=False) as z:
                face, bary = z["face"], z["bary"]
            if face.shape == (478,) and bary.shape == (478, 3):
                return TemplateAnchors.from_faces(tris, face, bary)
            log.warning("ICT landmark cache %s has wrong shapes; rebuilding", path)
        except (OSError, ValueError, KeyError) as exc:
            log.warning("ICT landmark cache %s unreadable (%s); rebuilding", path, exc)
    ls = detect_landmarks(neutral, tris[keep], up=np.array([0.0, 1.0, 0.0]),
                          forward=np.array([0.0, 0.0, 1.0]))
    face = np.where(ls.face >= 0, keep[np.maximum(ls.face, 0)], -1)
    face[IRIS] = -1
    bary = np.where(face[:, None] >= 0, ls.bary, 0.0)
    if cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npz.tmp")
        os.close(fd)
        try:
            with open(tmp, "wb") as fh:
                np.savez(fh, face=face, bary=bary)
            os.replace(tmp, path)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    return TemplateAnchors.from_faces(tris, face, bary)


def rig_welded(welded: Any, landmarks: Any, ict: Any,
               controls: Sequence[str] = ctl.LEARNED) -> tuple[list[np.ndarray],
                                                                    TransferResult]:
    """``fit_and_transfer`` on a ``WeldedMesh``; returns per-primitive (K, N_p, 3) float32
    world-space morph deltas (``welded.scatter``) and the result."""
    res = fit_and_transfer(welded.vertices, welded.faces, landmarks, ict, controls)
    return welded.scatter(res.deltas), res
