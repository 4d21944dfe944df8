"""Find a head's frontal frame (up, forward) in any orientation.

Search: for each of the 6 axis directions taken as ``forward`` we render one small frontal view
(``SEARCH_SIZE`` pixels) and run the detector on it rolled by 0/90/180/270 degrees (an image
rotation, so the 24 axis-aligned frames cost 6 renders); MediaPipe copes with rolled faces, so
the rolls of one axis stop at the first candidate that fits well (``GOOD_RESIDUAL``).

Scoring: every detection is lifted onto the surface and scored by the residual of a similarity
fit of the lifted 3D landmarks to MediaPipe's canonical template (``detect.template_landmarks``),
relative to the template's size, plus ``SYMMETRY_WEIGHT`` x the left/right asymmetry of the
fitted points as a tie-breaker (and a penalty for landmarks that did not land). Detector
confidence is not used: on a cartoon head a side view can out-score the front, but its lifted
points do not fit a face (a profile fits at ~0.3-0.7, a frontal ICT face at ~0.1).

Refinement: the best candidate's fit rotation maps the template's +Y/+Z to the head's
up/forward; we re-render at that frame, framed on the candidate's landmarks, and fit again
(``REFINE_STEPS`` times), which also corrects tilts. A refined frame within ``SNAP_DEG`` of an
axis-aligned one is snapped to it.

Small faces: if the refined best does not fit well, a second pass renders at twice the size and
also looks in top-centre crops (``SMALL_FACE_CROPS``), for busts and bodies whose face is small
in the view.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from toporig_cli.landmarks.detect import FaceDetector, mirror_index, template_landmarks
from toporig_cli.landmarks.lift import Lift, lift_pixels
from toporig_cli.landmarks.render import RayTarget, frame_mesh, head_frame, render

SEARCH_SIZE = 256
SYMMETRY_WEIGHT = 0.25
REFINE_STEPS = 2
SMALL_FACE_CROPS = ((0.25, 0.0, 0.75, 0.5), (0.375, 0.0, 0.625, 0.25))
"""Top-centre windows (x0, y0, x1, y1 fractions) searched when no face fills the view: where a
bust's or a body's head is once the frame is upright (MediaPipe's face detector sees a 128 px
image, so a small face needs a crop, not more pixels)."""
FOCUS_MARGIN = 1.6
"""Refinement views are framed on the candidate's landmarks with this margin."""
MIN_FIT_POINTS = 200
"""A detection must lift at least this many of the 468 face points to be scored."""
GOOD_RESIDUAL = 0.15
"""A candidate fitting the template this well ends the roll search for its forward axis (and
the search at larger sizes). ICT heads fit at ~0.10."""
MAX_RESIDUAL = 0.3
"""A final fit worse than this is not a face (a profile seen as a face fits at ~0.3)."""
SNAP_DEG = 3.0
"""A refined frame this close to an axis-aligned one is snapped to it."""
AXES = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]],
                np.float64)


def similarity_fit(src: np.ndarray, dst: np.ndarray
                   ) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares similarity ``dst ~ s * R @ src + t`` (Umeyama) of points (N, 3) -> (s, R
    (3, 3) proper rotation, t (3,))."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    cov = b.T @ a / len(src)
    u, sig, vt = np.linalg.svd(cov)
    d = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        d[2] = -1.0
    rot = u @ np.diag(d) @ vt
    var = (a ** 2).sum() / len(src)
    s = float((sig * d).sum() / var) if var > 0 else 1.0
    return s, rot, mu_d - s * rot @ mu_s


@dataclass
class FitScore:
    """How well lifted landmarks fit the template.

    Attributes:
        residual: RMS fit residual / template RMS radius (dimensionless).
        symmetry: RMS left/right asymmetry of the fitted points / template RMS radius.
        score: residual + SYMMETRY_WEIGHT * symmetry (lower is better; inf if unusable).
        scale, rotation, translation: the similarity mapping template -> world.
        count: number of face points used.
    """

    residual: float
    symmetry: float
    score: float
    scale: float = 1.0
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    count: int = 0


def score_landmarks(points: np.ndarray) -> FitScore:
    """Score lifted points (478, 3) (NaN where missing) against the template."""
    tmpl = template_landmarks()[:468]
    pts = points[:468]
    ok = np.isfinite(pts).all(1)
    if ok.sum() < MIN_FIT_POINTS:
        return FitScore(np.inf, np.inf, np.inf, count=int(ok.sum()))
    s, rot, t = similarity_fit(tmpl[ok], pts[ok])
    if not s > 0:
        return FitScore(np.inf, np.inf, np.inf, count=int(ok.sum()))
    radius = float(np.sqrt(((tmpl - tmpl.mean(0)) ** 2).sum(1).mean()))
    local = (pts - t) @ rot / s  # world -> template frame, (468, 3)
    residual = float(np.sqrt(((local[ok] - tmpl[ok]) ** 2).sum(1).mean())) / radius
    mirror = mirror_index()[:468]
    both = ok & ok[mirror]
    asym = local[mirror] * np.array([-1.0, 1.0, 1.0]) - local
    symmetry = float(np.sqrt((asym[both] ** 2).sum(1).mean())) / radius if both.any() else np.inf
    # missing points count against the candidate
    score = residual + SYMMETRY_WEIGHT * symmetry + 0.5 * (1.0 - ok.mean())
    return FitScore(residual, symmetry, score, s, rot, t, int(ok.sum()))


@dataclass
class Orientation:
    """Result of the orientation search.

    Attributes:
        up, forward: (3,) unit vectors (world) of the head frame.
        fit: the template fit at that frame.
        tried: human-readable list of the candidates tried and their outcome.
    """

    up: np.ndarray
    forward: np.ndarray
    fit: FitScore | None
    tried: list[str]


def _unroll(pixels: np.ndarray, k: int, size: int) -> np.ndarray:
    """Map pixel coords (N, 2+) on ``np.rot90(img, k)`` back to the unrotated square image."""
    u, v = pixels[:, 0], pixels[:, 1]
    s = float(size)
    if k == 1:
        return np.stack([s - v, u], 1)
    if k == 2:
        return np.stack([s - u, s - v], 1)
    if k == 3:
        return np.stack([v, s - u], 1)
    return pixels[:, :2].copy()


def _axis_name(v: np.ndarray) -> str:
    i = int(np.abs(v).argmax())
    return ("+" if v[i] > 0 else "-") + "XYZ"[i]


def _frame_from_fit(fit: FitScore) -> tuple[np.ndarray, np.ndarray]:
    up = fit.rotation @ np.array([0.0, 1.0, 0.0])
    fwd = fit.rotation @ np.array([0.0, 0.0, 1.0])
    return up, fwd


def _snap(up: np.ndarray, fwd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lim = np.cos(np.radians(SNAP_DEG))
    out = []
    for v in (up, fwd):
        a = AXES[np.argmax(AXES @ v)]
        out.append(a if a @ v > lim else v)
    if abs(out[0] @ out[1]) > 1e-9:
        return up, fwd
    return out[0], out[1]


def detect_cropped(detector: FaceDetector, rgb: np.ndarray,
                   crop: tuple[float, float, float, float] | None = None) -> np.ndarray | None:
    """Detect on ``rgb`` (H, W, 3), or on its sub-window ``crop`` = (x0, y0, x1, y1) as fractions
    of the width/height; returns (478, 3) landmarks in full-image pixels, or None."""
    if crop is None:
        return detector.detect(rgb)
    h, w = rgb.shape[:2]
    x0, x1 = int(crop[0] * w), int(crop[2] * w)
    y0, y1 = int(crop[1] * h), int(crop[3] * h)
    lm = detector.detect(np.ascontiguousarray(rgb[y0:y1, x0:x1]))
    if lm is None:
        return None
    lm[:, 0] += x0
    lm[:, 1] += y0
    return lm


def view_fit(target: RayTarget, detector: FaceDetector, up: np.ndarray, fwd: np.ndarray,
             size: int = SEARCH_SIZE, roll: int = 0, focus: np.ndarray | None = None,
             **shading) -> tuple[FitScore | None, Lift | None]:
    """Render the frontal view of frame (up, fwd) (framed on ``focus`` (N, 3) points with
    ``FOCUS_MARGIN`` when given), detect (image rolled by ``roll`` x 90 deg), lift and score."""
    if focus is not None and len(focus) >= MIN_FIT_POINTS:
        cam = frame_mesh(target.vertices, up, fwd, width=size, height=size,
                         margin=FOCUS_MARGIN, focus=focus)
    else:
        cam = frame_mesh(target.vertices, up, fwd, width=size, height=size)
    res = render(None, None, cam, target=target, **shading)
    return _fit_image(target, detector, res.rgb, cam, roll)


def _fit_image(target, detector, rgb, cam, roll, crop=None):
    lm = detect_cropped(detector, np.ascontiguousarray(np.rot90(rgb, roll)), crop)
    if lm is None:
        return None, None
    lift = lift_pixels(target, cam, _unroll(lm, roll, cam.width))
    return score_landmarks(lift.points), lift


def _forward_candidates(up: np.ndarray | None, forward: np.ndarray | None) -> list[np.ndarray]:
    if forward is not None:
        return [np.asarray(forward, np.float64) / np.linalg.norm(forward)]
    if up is not None:
        u = np.asarray(up, np.float64) / np.linalg.norm(up)
        fwds = [a for a in AXES if abs(a @ u) < 0.5]
        if len(fwds) < 4:  # up not axis-aligned: sample forwards perpendicular to it
            e = head_frame(u, AXES[np.argmin(np.abs(AXES @ u))])
            fwds = [e[2], -e[2], e[0], -e[0]]
        return fwds
    return list(AXES)


def _search_pass(target, detector, fwds, up, size, crops, tried, shading):
    """Best (score, focus points (N, 3), fit) over the candidate views of one pass, or None."""
    best = None
    for f in fwds:
        if up is not None:
            ref_up = np.asarray(up, np.float64)
            rolls = [0]
        else:
            ref_up = AXES[np.argmin(np.abs(AXES @ f))]
            ref_up = ref_up - f * (ref_up @ f)
            rolls = [0, 1, 2, 3]
        frame = head_frame(ref_up, f)
        cam = frame_mesh(target.vertices, frame[1], frame[2], width=size, height=size)
        rgb = render(None, None, cam, target=target, **shading).rgb
        for k, crop in ((k, c) for k in rolls for c in crops):
            fit, lift = _fit_image(target, detector, rgb, cam, k, crop)
            label = (f"forward {_axis_name(f)} roll {90 * k} at {size} px"
                     + ("" if crop is None else " top crop"))
            if fit is None:
                tried.append(f"{label}: no face")
                continue
            tried.append(f"{label}: fit residual {fit.residual:.3f}, asymmetry "
                         f"{fit.symmetry:.3f}, {fit.count} points")
            if np.isfinite(fit.score) and (best is None or fit.score < best[0]):
                best = (fit.score, lift.points[lift.valid], fit)
            if fit.residual < GOOD_RESIDUAL:
                break  # the detector copes with roll; other rolls would find the same face
    return best


def _refine(target, detector, best, up, forward, shading) -> FitScore:
    """Re-render frontally at the fitted frame (framed on the landmarks) and re-fit."""
    _, focus, fit = best
    for _ in range(REFINE_STEPS):
        new_up, new_fwd = _frame_from_fit(fit)
        if up is not None:
            new_up = np.asarray(up, np.float64)
        if forward is not None:
            new_fwd = np.asarray(forward, np.float64)
        frame = head_frame(new_up, new_fwd)
        new_fit, new_lift = view_fit(target, detector, frame[1], frame[2], size=SEARCH_SIZE,
                                     focus=focus, **shading)
        if new_fit is None or not np.isfinite(new_fit.score):
            break
        fit, focus = new_fit, new_lift.points[new_lift.valid]
    return fit


def find_orientation(target: RayTarget, detector: FaceDetector, *, up: np.ndarray | None = None,
                     forward: np.ndarray | None = None, size: int = SEARCH_SIZE,
                     **shading) -> Orientation:
    """Search the head's (up, forward); either may be fixed by the caller (the other is then
    searched among the axes perpendicular to it). Candidates are rendered at ``size`` pixels;
    unless the refined best fits well (``GOOD_RESIDUAL``), a second pass renders at twice that
    and looks in top-centre crops too. Returns ``fit=None`` if no candidate worked."""
    tried: list[str] = []
    fwds = _forward_candidates(up, forward)
    fit = None
    for psize, crops in ((size, (None,)), (2 * size, (None,) + SMALL_FACE_CROPS)):
        best = _search_pass(target, detector, fwds, up, psize, crops, tried, shading)
        if best is not None:
            refined = _refine(target, detector, best, up, forward, shading)
            if fit is None or refined.score < fit.score:
                fit = refined
        if fit is not None and fit.residual < GOOD_RESIDUAL:
            break
    if fit is None:
        return Orientation(np.asarray(up if up is not None else [0, 1, 0], np.float64),
                           np.asarray(forward if forward is not None else [0, 0, 1], np.float64),
                           None, tried)
    final_up, final_fwd = _frame_from_fit(fit)
    if up is not None:
        final_up = np.asarray(up, np.float64)
    if forward is not None:
        final_fwd = np.asarray(forward, np.float64)
    frame = head_frame(*_snap(*head_frame(final_up, final_fwd)[1:]))
    return Orientation(frame[1], frame[2], fit, tried)
