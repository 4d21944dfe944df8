"""Non-rigid fit of the ICT template to a target surface (paper App. A, stage 2); the rest of
the classical pipeline is ``prior.transfer``.

The whole pipeline:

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

import logging
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.spatial import cKDTree

from toporig_cli.core.geometry import edge_counts, vertex_normals
from toporig_cli.prior.seams import SEAM_DEAD_ZONE, SEAM_RADIUS, near_seams, seam_labels

log = logging.getLogger(__name__)

FIT_REGION = (0, 11247)
"""ICT vertex ids (inclusive) that are fitted: face 0-9408 plus head and neck 9409-11247."""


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


def boundary_edges(faces: np.ndarray) -> np.ndarray:
    """(B, 2) int64 edges used by exactly one triangle of (F, 3)."""
    uniq, count = edge_counts(faces)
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
            kk = min(4, len(bpts))  # a nearly closed mouth leaves a sample or two
            bd, bj = btree.query(v[tb], k=kk)
            bd, bj = bd.reshape(len(tb), kk), bj.reshape(len(tb), kk)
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
