"""The prior stage: a template's expressions carried onto a head's own vertices, at full
resolution, with per-vertex confidence features (the input the TopoRig residual corrects).

Stages of ``transfer_expressions``:

1. ``align``: a trimmed similarity takes the head's landmarks onto the template's
   (``prior.align``); landmarks far off after it (bad detections) leave the warp. With a
   template that carries identity modes, its identity is fitted to the head's landmarks and
   surface first (``prior.identity``) and the head aligned again onto the fitted template.
2. ``warp``: a stiff thin-plate spline takes the template's landmarks onto the head's aligned
   ones, applied to every template vertex, so the template wraps the head's identity; then
   ``register`` pulls the warped template's skin onto the head's surface (``prior.register``),
   and the template's lash cards follow the lid margins they are rooted in.
3. ``correspond``: every head vertex takes its closest point on the warped template among
   triangles of the same part (skin, eyeballs, teeth, gums/tongue; per connected component),
   whose normal agrees and, around the lip and lid seams, of the same side (upper lip never
   draws from lower lip), ``prior.surface``; a tooth or gum draws from its own jaw; a lash
   card draws from the template's lashes, welded to the lid or not (``prior.lashes``).
4. ``carry``: the template's deltas, barycentric at that point, averaged around the faces a
   target folds or tears (``prior.smoothing``), mapped back to the head's frame; a blink is
   lengthened where the head's eyes open wider than the template's (``prior.lids``).

Dimension letters: V head vertices, F head faces, K controls, L = 478 landmarks, N template
vertices, T template triangles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toporig_cli.controls import ICT_NAMES, LEARNED
from toporig_cli.core.geometry import vertex_normals
from toporig_cli.core.threads import each
from toporig_cli.errors import LandmarkError
from toporig_cli.prior.align import Similarity, align_landmarks
from toporig_cli.prior.identity import IdentityConfig, fit_identity
from toporig_cli.prior.lashes import follow_lids, match_welded_cards
from toporig_cli.prior.lids import close_lids
from toporig_cli.prior.register import RegisterConfig, register_template
from toporig_cli.prior.seams import (MEDIAPIPE_SEAMS, SEAM_DEAD_ZONE, SEAM_RADIUS, near_seams,
                                     seam_labels)
from toporig_cli.prior.smoothing import smooth_folds, smooth_within
from toporig_cli.prior.surface import at_points, closest_on_surface, unit_face_normals
from toporig_cli.prior.template import (GROUPS, LASHES, Template, bundled_template,
                                        control_index, sided)
from toporig_cli.prior.transfer import component_groups, mesh_components

CONFIDENCE_CHANNELS: tuple[str, ...] = ("distance", "normal_agreement", "side", "seam_band")
"""Per-vertex confidence features: distance to the matched template point (in tenths of the
template's head height), dot of the head and template normals there, lip/lid side (+1 upper,
-1 lower, 0 outside the seam bands), and 1 inside a seam band."""


@dataclass(frozen=True)
class PriorConfig:
    """Settings of ``transfer_expressions``.

    Attributes:
        smoothing: TPS regularization relative to the landmarks' mean squared spread (10: a
            stiff warp, since detection noise makes a tight one hurt and ``register`` fits the
            surface after it; chosen on a built val split; the classical baseline uses 1.0;
            with the bundled correction, 1.0 gave val MAE 0.0987 / 0.0801 mm against 0.0941 /
            0.0776 on ICT topology / remeshed, and read no better on the 16 generated heads
            of ``benchmarks/make_eval_heads.py``: 294 / 624 classifier passes against 290).
        outlier_ratio: landmarks farther than this x the median residual after the
            similarity leave the warp.
        candidates: template triangles tried per head vertex.
        normal_min: cos of the largest normal disagreement allowed (~70 deg).
        sides: keep lip and lid sides apart (``prior.seams``).
        smooth: one-ring averaging passes over all the carried deltas, along edges whose ends
            share part and side (``prior.smoothing``; 0: the classical baseline's 2 blur
            motion that is sharp and right, most on coarse heads; with the correction, 1 / 2
            passes: val MAE 0.0943 / 0.0807 and 0.0950 / 0.0856 mm, generated heads 294 and
            281 passes, against 0.0941 / 0.0776 mm and 290 for 0; transfer reads 312).
        fold_passes, fold_rings, fold_stretch: one-ring averaging passes, per control, only
            within ``fold_rings`` of the faces it folds or stretches past ``fold_stretch`` x
            (``smooth_folds``: closest points jumping between template triangles).
        smooth_lids: average inside the lid bands too.
        register: the non-rigid refinement of the warped template onto the head's surface
            (``prior.register``); None skips it.
        identity: the fit of the template's identity modes to the head before the warp
            (``prior.identity``); None, or a template without modes, skips it.
        jaw_sides: a head's teeth and gums draw from the template's parts of their own jaw
            (``jaw_sides``).
        close_lids: lengthen each blink until the lid gap closes as the template's does
            (``prior.lids.close_lids``).
    """

    smoothing: float = 10.0
    outlier_ratio: float = 4.0
    candidates: int = 16
    normal_min: float = 0.35
    sides: bool = True
    smooth: int = 0
    fold_passes: int = 2
    fold_rings: int = 1
    fold_stretch: float = 2.0
    smooth_lids: bool = False
    register: RegisterConfig | None = RegisterConfig()
    identity: IdentityConfig | None = IdentityConfig()
    jaw_sides: bool = True
    close_lids: bool = True


CLASSICAL = PriorConfig(smoothing=1.0, register=None, identity=None, jaw_sides=False,
                        close_lids=False, smooth=2, fold_passes=0)
"""The classical landmark-RBF transfer (eval's ``rbf`` baseline): the TPS warp, lip/lid side-
and normal-aware closest point."""


@dataclass
class Prior:
    """Attributes:
        deltas: (K, V, 3) float32 world-space deltas, one per ``controls`` entry.
        controls: ICT names.
        confidence: (V, 4) float32, ``CONFIDENCE_CHANNELS``.
        face: (V,) int64 matched template triangle; bary: (V, 3) float64.
        to_template: the similarity taking the head into the template's frame (deltas there
            are ``to_template.apply_vectors(deltas)``).
    """

    deltas: np.ndarray
    controls: tuple[str, ...]
    confidence: np.ndarray
    face: np.ndarray
    bary: np.ndarray
    to_template: Similarity | None = None


def tps_warp(src: np.ndarray, dst: np.ndarray, points: np.ndarray,
             smoothing: float = 1e-3, chunk: int = 256) -> np.ndarray:
    """Thin-plate-spline (r^2 log r kernel, affine part) warp taking ``src`` (L, 3) near
    ``dst`` (L, 3), applied to ``points`` (N, 3). ``smoothing`` is relative to the landmarks'
    mean squared spread.

    The system of ``scipy.interpolate.RBFInterpolator(kernel="thin_plate_spline", degree=1)``
    (the affine part on coordinates centred and scaled to the landmarks' box), solved and
    evaluated here in ``chunk``-point blocks on two threads: the same warp to rounding, in
    half the time, without importing scipy.interpolate (0.4 s)."""
    from scipy.spatial.distance import cdist

    src, points = np.asarray(src, np.float64), np.asarray(points, np.float64)
    spread = float(((src - src.mean(0)) ** 2).sum(1).mean())
    lo, hi = src.min(0), src.max(0)
    shift, scale = (lo + hi) / 2, np.where(hi > lo, (hi - lo) / 2, 1.0)
    n = len(src)
    lhs = np.zeros((n + 4, n + 4))
    lhs[:n, :n] = _tps_kernel(cdist(src, src)) + smoothing * spread * np.eye(n)
    lhs[:n, n:] = _affine(src, shift, scale)
    lhs[n:, :n] = lhs[:n, n:].T
    rhs = np.zeros((n + 4, 3))
    rhs[:n] = np.asarray(dst, np.float64) - src
    coeffs = np.linalg.solve(lhs, rhs)
    out = points.copy()

    def block(start: int) -> None:
        p = points[start:start + chunk]
        out[start:start + chunk] += (_tps_kernel(cdist(p, src)) @ coeffs[:n]
                                     + _affine(p, shift, scale) @ coeffs[n:])

    each(block, range(0, len(points), chunk))
    return out


def _tps_kernel(r: np.ndarray) -> np.ndarray:
    """r^2 log r, 0 at r = 0."""
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.square(r) * np.log(r)
    k[r == 0] = 0.0
    return k


def _affine(x: np.ndarray, shift: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """(N, 4): 1 and the coordinates centred and scaled."""
    return np.concatenate([np.ones((len(x), 1)), (x - shift) / scale], axis=1)


def side_of(labels: np.ndarray) -> np.ndarray:
    """Seam labels (``seam_labels``: odd above, even below, 0 none) -> +1 / -1 / 0."""
    return np.where(labels == 0, 0, np.where(labels % 2 == 1, 1, -1))


def transfer_expressions(vertices: np.ndarray, faces: np.ndarray, landmarks: np.ndarray,
                         controls: tuple[str, ...] = LEARNED, template: Template | None = None,
                         config: PriorConfig = PriorConfig()) -> Prior:
    """The template's ``controls`` on a welded head (see the module docstring).

    Args:
        vertices: (V, 3) welded world positions, any units and pose; faces: (F, 3).
        landmarks: (L, 3) MediaPipe-478 world points on the surface (NaN where missing).
        controls: ICT names, in output order.
        template: default the bundled one.
    Returns:
        ``Prior``. Raises LandmarkError with fewer than 4 usable landmarks.
    """
    tmpl = template if template is not None else bundled_template()
    kidx = control_index(tuple(controls))
    faces = np.asarray(faces, np.int64)
    fit = fit_to_head(vertices, faces, landmarks, tmpl, config)
    tv, tlm, warped = fit.head, fit.landmarks, fit.template
    normals = vertex_normals(tv, faces)
    face, bary, dist = _correspond(fit, tmpl, faces, normals, config)
    head_group, head_lab, to_t = fit.head_group, fit.head_lab, fit.to_template
    tmpl_lm = tmpl.landmarks
    corners = tmpl.faces[face]
    expr = tmpl.deltas[kidx]
    out = at_points(expr, corners, bary)
    frozen = head_lab > 2 if not config.smooth_lids else np.zeros(len(tv), bool)
    out = smooth_within(out, faces, head_group, head_lab, frozen, config.smooth)
    out = smooth_folds(out, tv, faces, head_group, head_lab, frozen, config.fold_passes,
                       config.fold_rings, config.fold_stretch)
    if config.close_lids and config.sides:
        t_lab = seam_labels(tmpl.vertices, tmpl_lm, np.array([0.0, 1.0, 0.0]), MEDIAPIPE_SEAMS,
                            SEAM_RADIUS, SEAM_DEAD_ZONE)
        t_lab[~sided(tmpl.group)] = 0
        out, _ = close_lids(out, tuple(controls), (tv, head_lab, tlm),
                            (tmpl.vertices, t_lab, tmpl_lm, tmpl.deltas))
    deltas = to_t.inverse().apply_vectors(out).astype(np.float32)
    height = float(np.ptp(tmpl.vertices[:, 1]))
    agree = np.einsum("vc,vc->v", unit_face_normals(warped, tmpl.faces)[face], normals)
    band = near_seams(tv, tlm, MEDIAPIPE_SEAMS, SEAM_RADIUS)
    confidence = np.stack([dist / (0.1 * height), agree, side_of(head_lab), band], 1)
    return Prior(deltas=deltas, controls=tuple(controls), confidence=confidence.astype(np.float32),
                 face=face, bary=bary, to_template=to_t)


@dataclass
class HeadFit:
    """The template fitted onto a head (``fit_to_head``), in the template's frame.

    Attributes:
        to_template: the similarity taking the head into the template's frame.
        head: (V, 3) head vertices there; landmarks: (L, 3) head landmarks there.
        template: (N, 3) template vertices, warped and (with ``config.register``) registered.
        components: (V,) connected component of each head vertex; head_group: (V,) the
            template part each takes; head_lab / template_lab: (V,) / (N,) seam labels
            (``seam_labels``; 0 outside the seam bands).
    """

    to_template: Similarity
    head: np.ndarray
    landmarks: np.ndarray
    template: np.ndarray
    components: np.ndarray
    head_group: np.ndarray
    head_lab: np.ndarray
    template_lab: np.ndarray


def fit_to_head(vertices: np.ndarray, faces: np.ndarray, landmarks: np.ndarray, tmpl: Template,
                config: PriorConfig = PriorConfig()) -> HeadFit:
    """Stages 1-2: align, warp and register the template onto the head (module docstring).

    Each connected component of the head takes the template part most of its vertices are
    nearest to (so a separate eyeball never takes lid motion and a lid never takes the
    eyeball's); with ``config.sides`` head and template get lip/lid seam labels. Raises
    LandmarkError with fewer than 4 usable landmarks."""
    verts = np.asarray(vertices, np.float64)
    pts = np.asarray(landmarks, np.float64)
    tmpl_v, tmpl_lm = tmpl.vertices, tmpl.landmarks
    to_t, _ = align_landmarks(pts, tmpl_lm)
    tv, tlm = to_t.apply(verts), to_t.apply(pts)
    if config.identity is not None and tmpl.identity is not None:
        mode_lm = np.einsum("mlkc,lk->mlc", tmpl.identity[:, tmpl.anchors.ids],
                            tmpl.anchors.weights)
        tmpl_v = fit_identity(tmpl.vertices, tmpl.identity, tmpl.group == 0, tmpl_lm, mode_lm,
                              tv, faces, tlm, config.identity)
        tmpl_lm = tmpl.anchors.evaluate(tmpl_v)
        to_t, _ = align_landmarks(pts, tmpl_lm)
        tv, tlm = to_t.apply(verts), to_t.apply(pts)
    ok = np.isfinite(tlm).all(1) & np.isfinite(tmpl_lm).all(1)
    res = np.linalg.norm(np.where(ok[:, None], tlm - tmpl_lm, 0.0), axis=1)
    ok &= res <= config.outlier_ratio * np.median(res[ok])
    if ok.sum() < 4:
        raise LandmarkError(f"only {int(ok.sum())} landmarks agree with the template")
    warped = tps_warp(tmpl_lm[ok], tlm[ok], tmpl_v, config.smoothing)
    up = np.array([0.0, 1.0, 0.0])
    comps = mesh_components(faces, len(tv))
    head_group = component_groups(tv, comps, warped, tmpl.group)
    head_lab = np.zeros(len(tv), np.int64)
    t_lab = np.zeros(len(warped), np.int64)
    if config.sides:
        head_lab = seam_labels(tv, tlm, up, MEDIAPIPE_SEAMS, SEAM_RADIUS, SEAM_DEAD_ZONE)
        head_lab[~sided(head_group)] = 0
        t_lab = seam_labels(warped, tmpl.anchors.evaluate(warped), up, MEDIAPIPE_SEAMS,
                            SEAM_RADIUS, SEAM_DEAD_ZONE)
        t_lab[~sided(tmpl.group)] = 0
    if config.register:
        moved = register_template(warped, tmpl.faces, tmpl.group == 0, t_lab, tv, faces,
                                  head_group[faces[:, 0]] == 0, head_lab, config.register)
        warped = follow_lids(warped, moved, tmpl.group)
    return HeadFit(to_t, tv, tlm, warped, comps, head_group, head_lab, t_lab)


def _correspond(fit: HeadFit, tmpl: Template, faces: np.ndarray, normals: np.ndarray,
                config: PriorConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest compatible point of every head vertex on the fitted template: face (V,),
    bary (V, 3), dist (V,) (template units). Compatible: the same part, with ``config.sides``
    the same lip/lid side, and a tooth or gum on its own jaw. A lash card, a component of its
    own or welded to a lid (``prior.lashes``), matches the template's cards from either side."""
    tv, warped, head_group, head_lab = fit.head, fit.template, fit.head_group, fit.head_lab
    v = len(tv)
    tri_group = tmpl.group[tmpl.faces[:, 0]]
    lab3 = fit.template_lab[tmpl.faces]
    tri_lab = np.where((lab3 == lab3[:, :1]).all(1), lab3[:, 0], 0)
    jaw, t_jaw = jaw_sides(warped, tmpl, tv, fit.components, head_group) if config.jaw_sides \
        else (np.full(v, -1), np.full(len(warped), -1))
    tri_jaw = t_jaw[tmpl.faces[:, 0]]
    face = np.zeros(v, np.int64)
    bary = np.zeros((v, 3))
    dist = np.zeros(v)

    def match(key: list[int]) -> None:
        g, lab, j = key
        sel = np.flatnonzero((head_group == g) & (head_lab == lab) & (jaw == j))
        allowed = tri_group == g
        if lab and (allowed & ((tri_lab == lab) | (tri_lab == 0))).any():
            allowed &= (tri_lab == lab) | (tri_lab == 0)
        if j >= 0 and (allowed & (tri_jaw == j)).any():
            allowed &= tri_jaw == j
        f, b, d, _ = closest_on_surface(warped, tmpl.faces, tv[sel], normals[sel], allowed,
                                        config.candidates,
                                        -2.0 if g == LASHES else config.normal_min)
        face[sel], bary[sel], dist[sel] = f, b, d

    keys = np.unique(np.stack([head_group, head_lab, jaw], 1), axis=0).tolist()
    each(match, keys)
    match_welded_cards(tv, faces, head_group == 0, head_lab, warped, tmpl.faces, tmpl.group,
                       tri_lab, face, bary, dist, config.candidates)
    return face, bary, dist


def jaw_sides(warped: np.ndarray, tmpl: Template, tv: np.ndarray, comps: np.ndarray,
              head_group: np.ndarray, share: float = 0.8) -> tuple[np.ndarray, np.ndarray]:
    """Upper (0) or lower (1) jaw of the teeth and gums/tongue, for the head (V,) and the
    template (N,); -1 elsewhere. A template vertex is lower when jawOpen moves it more than a
    quarter of its part's largest jawOpen motion; a head component takes the side most of its
    vertices are nearest to, when at least ``share`` of them agree (a closed mouth puts lower
    teeth within a millimetre of upper ones, and a tooth must move with its own jaw)."""
    from scipy.spatial import cKDTree

    motion = np.linalg.norm(tmpl.deltas[ICT_NAMES.index("jawOpen")], axis=1)
    t_jaw = np.full(len(warped), -1, np.int64)
    jaw = np.full(len(tv), -1, np.int64)
    for g in (GROUPS.index("teeth"), GROUPS.index("gums_tongue")):
        tsel = np.flatnonzero(tmpl.group == g)
        hsel = np.flatnonzero(head_group == g)
        if len(tsel) == 0:
            continue
        t_jaw[tsel] = motion[tsel] > 0.25 * motion[tsel].max()
        if len(hsel) == 0:
            continue
        near = t_jaw[tsel][cKDTree(warped[tsel]).query(tv[hsel])[1]]
        ids, inv = np.unique(comps[hsel], return_inverse=True)
        lower = np.bincount(inv, weights=near, minlength=len(ids)) / np.bincount(inv)
        side = np.where(lower >= share, 1, np.where(lower <= 1 - share, 0, -1))
        jaw[hsel] = side[inv]
    return jaw, t_jaw

