"""Find a head's frontal frame (up, forward) in any orientation.

Search, in phases that stop as soon as a candidate fits well (``GOOD_RESIDUAL``):

1. Axis views: for each of the 6 axis directions taken as ``forward`` one small frontal view
   (``SEARCH_SIZE`` px), run through the detector rolled by 0/90/180/270 degrees (an image
   rotation: 24 axis-aligned frames for 6 renders), conventional frames first
   (``SEARCH_AXES``, ``UPRIGHT``). A head in a plain frame ends here, most in the first view.
2. Turned views (a finer yaw/pitch search): views yawed by ``TURNS`` around the frames of the
   best candidates so far (a face seen at 30-60 deg off an axis is often found in some view,
   badly), or around every axis frame when nothing was found; every view of this phase is also
   shaded in the other ``shading.STYLES`` when the headlight shows no face, and the detector
   runs with lower confidence thresholds (``detect.SENSITIVE_CONFIDENCE``): the fit residual,
   not the detector, is the guard against false faces.
3. Small faces: the axis views at twice the size, in top-centre crops (``SMALL_FACE_CROPS``),
   for busts and bodies whose face is small in the view (sensitive detector, headlight and
   key light).

Scoring (``fit``): every detection is lifted onto the surface and fitted to MediaPipe's
canonical face; candidates are ranked by the core fit (``FitScore.rank``), so a partial
detection of a turned face is a seed. Detector confidence is not used: on a cartoon head a side view can
out-score the front, but its lifted points do not fit a face (a profile fits at ~0.3-0.7, a
frontal ICT face at ~0.1).

Refinement: the ``REFINE_CANDIDATES`` best distinct candidates are refined: the fit rotation maps
the template's +Y/+Z to the head's up/forward; we re-render at that frame, framed on the
candidate's landmarks, and fit again (up to ``REFINE_STEPS`` times), which also corrects
tilts. The refined candidate with the best full score wins. A refined frame within ``SNAP_DEG``
of an axis-aligned one is snapped to it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from toporig_cli.landmarks.detect import FaceDetector, shared_detector
from toporig_cli.landmarks.fit import MIN_FIT_POINTS, FitScore, score_landmarks
from toporig_cli.landmarks.lift import lift_pixels
from toporig_cli.landmarks.camera import Camera, frame_mesh, head_frame
from toporig_cli.landmarks.render import RayTarget, RenderResult, render, shade
from toporig_cli.landmarks.shading import STYLES

log = logging.getLogger(__name__)

SEARCH_SIZE = 256
REFINE_STEPS = 3
"""At most this many re-renders per refined candidate (it stops when the frame settles)."""
SETTLED_DEG = 1.0
REFINE_CANDIDATES = 3
DISTINCT_DEG = 25.0
"""Candidates whose frames differ by less than this are the same candidate."""
TURNS = ((35.0, 0.0), (-35.0, 0.0), (0.0, 30.0), (0.0, -30.0), (70.0, 0.0), (-70.0, 0.0))
"""(yaw, pitch) degrees of the turned views around a seed frame."""
BLIND_TURNS = ((45.0, 0.0), (-45.0, 0.0))
"""Turns around every axis frame when no view showed a face (with 4 rolls each)."""
SMALL_FACE_CROPS = ((0.25, 0.0, 0.75, 0.5), (0.375, 0.0, 0.625, 0.25))
"""Top-centre windows (x0, y0, x1, y1 fractions) searched when no face fills the view: where a
bust's or a body's head is once the frame is upright (MediaPipe's face detector sees a 128 px
image, so a small face needs a crop, not more pixels)."""
FOCUS_MARGIN = 1.6
"""Refinement views are framed on the candidate's landmarks with this margin."""
GOOD_RESIDUAL = 0.15
"""A candidate fitting the template this well ends the roll search for its forward axis (and
the search at larger sizes). ICT heads fit at ~0.10."""
MAX_RESIDUAL = 0.3
"""A final fit worse than this is not a face (a profile seen as a face fits at ~0.3)."""
SENSITIVE_MAX_RESIDUAL = 0.25
"""The stricter bound for detections of the sensitive detector: a sphere's or a box's false
face fits at 0.27-0.33; turned low-poly caricatures fit at ~0.15, cartoons at ~0.21."""
SNAP_DEG = 3.0
"""A refined frame this close to an axis-aligned one is snapped to it."""
AXES = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]],
                np.float64)
SEARCH_AXES = np.array([[0, 0, 1], [0, -1, 0], [0, 0, -1], [1, 0, 0], [-1, 0, 0], [0, 1, 0]],
                       np.float64)
"""The forward axes in the order the search tries them: the conventions first (glTF, OBJ and
most sculpts face +Z with +Y up; Blender's Z-up exports face -Y), so a plain head is found in
its first view."""
UPRIGHT = np.array([[0, 1, 0], [0, 0, 1], [1, 0, 0]], np.float64)
"""The up axis a view along a forward axis starts from: the first of these perpendicular to
it (+Y, or +Z when looking along Y), so a head in a conventional frame is upright at roll 0."""


@dataclass
class Orientation:
    """Result of the orientation search.

    Attributes:
        up, forward: (3,) unit vectors (world) of the head frame.
        fit: the template fit at that frame (None: no face found).
        tried: human-readable list of the views tried and their outcome.
        style: the shading style that showed the face (``shading.STYLES``).
        views: how many detector runs the search took.
        best_seen: (residual, the bound it had to meet) of the best-fitting detection.
        focus: (N, 3) the lifted landmarks of the best view (to frame the face on).
        sensitive: whether the face needed the sensitive detector.
    """

    up: np.ndarray
    forward: np.ndarray
    fit: FitScore | None
    tried: list[str]
    style: str = STYLES[0]
    views: int = 0
    best_seen: tuple[float, float] = (np.inf, MAX_RESIDUAL)
    focus: np.ndarray | None = None
    sensitive: bool = False


@dataclass
class Candidate:
    """A detection in one view: its fit, its lifted points (N, 3), the style that showed it,
    whether the sensitive detector found it."""

    fit: FitScore
    focus: np.ndarray
    style: str
    sensitive: bool = False

    @property
    def frame(self) -> tuple[np.ndarray, np.ndarray]:
        """(up, forward) that the fit maps the template's +Y/+Z to."""
        return self.fit.rotation[:, 1].copy(), self.fit.rotation[:, 2].copy()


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


def axis_name(v: np.ndarray) -> str:
    """'+X', '-Z', ...: the axis nearest a direction (3,)."""
    i = int(np.abs(v).argmax())
    return ("+" if v[i] > 0 else "-") + "XYZ"[i]


def _snap(up: np.ndarray, fwd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lim = np.cos(np.radians(SNAP_DEG))
    out = []
    for v in (up, fwd):
        a = AXES[np.argmax(AXES @ v)]
        out.append(a if a @ v > lim else v)
    if abs(out[0] @ out[1]) > 1e-9:
        return up, fwd
    return out[0], out[1]


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(a @ b, -1.0, 1.0))))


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


def styled(res: RenderResult, target: RayTarget, styles: tuple[str, ...], shading: dict):
    """(style, image) of a render in each of ``styles``, shaded lazily (the first is the
    render's own)."""
    for style in styles:
        yield style, res.rgb if style == STYLES[0] else shade(res, target, style, **shading)


class _Search:
    """The state of one orientation search: target, detectors, fixed axes, what was tried."""

    def __init__(self, target: RayTarget, detector: FaceDetector, up, forward, shading: dict):
        self.target, self.detector, self.shading = target, detector, shading
        self.up = None if up is None else np.asarray(up, np.float64)
        self.forward = None if forward is None else np.asarray(forward, np.float64)
        self.tried: list[str] = []
        self.views = 0
        self.sensitive: FaceDetector | None = None
        self.best_seen = (np.inf, MAX_RESIDUAL)
        """(residual, the bound it had to meet) of the best-fitting detection seen."""

    def fixed(self, up: np.ndarray, fwd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(up, forward) with the caller's fixed axes put back."""
        return (up if self.up is None else self.up), (fwd if self.forward is None else self.forward)

    def view(self, cam: Camera, label: str, rolls=(0,), crops=(None,), styles=STYLES[:1],
             sensitive: bool = False) -> list[Candidate]:
        """Render ``cam`` and detect in each roll x crop; further ``styles`` are tried only
        while none of the previous showed a face. Stops at a candidate that fits well."""
        res = render(None, None, cam, target=self.target, **self.shading)
        det = self.detector
        if sensitive:
            if self.sensitive is None:
                self.sensitive = shared_detector(sensitive=True)
            det = self.sensitive
        out: list[Candidate] = []
        for style, rgb in styled(res, self.target, styles, self.shading):
            seen = False
            for k in rolls:
                for crop in crops:
                    self.views += 1
                    name = (f"{label}{f' roll {90 * k}' if k else ''}"
                            f"{'' if crop is None else ' crop'}"
                            f"{'' if style == STYLES[0] else ' ' + style}")
                    lm = detect_cropped(det, np.ascontiguousarray(np.rot90(rgb, k)), crop)
                    if lm is None:
                        self.tried.append(f"{name}: no face")
                        continue
                    seen = True
                    lift = lift_pixels(self.target, cam, _unroll(lm, k, cam.width), lm[:, 2])
                    fit = score_landmarks(lift.points)
                    self.tried.append(f"{name}: fit {fit.residual:.3f} (core {fit.core:.3f}), "
                                      f"asymmetry {fit.symmetry:.3f}, {fit.count} points")
                    bound = SENSITIVE_MAX_RESIDUAL if sensitive else MAX_RESIDUAL
                    if fit.residual < self.best_seen[0]:
                        self.best_seen = (fit.residual, bound)
                    if np.isfinite(fit.rank) and not (sensitive and fit.residual > bound):
                        out.append(Candidate(fit, lift.points[lift.valid], style, sensitive))
                        if fit.residual < GOOD_RESIDUAL:
                            return out  # other rolls/styles would find the same face
            if seen:
                break
        return out

    def axis_views(self, size: int, crops=(None,), styles=STYLES[:1],
                   sensitive: bool = False) -> list[Candidate]:
        out = []
        for f in _forward_candidates(self.up, self.forward):
            if self.up is not None:
                ref_up, rolls = self.up, (0,)
            else:
                ref_up = _upright(f)
                ref_up, rolls = ref_up - f * (ref_up @ f), (0, 1, 2, 3)
            frame = head_frame(ref_up, f)
            cam = frame_mesh(self.target.vertices, frame[1], frame[2], width=size, height=size)
            out += self.view(cam, f"forward {axis_name(f)} at {size} px", rolls, crops, styles,
                             sensitive)
            if out and min(c.fit.residual for c in out) < GOOD_RESIDUAL:
                break
        return out

    def turned_views(self, seeds: list[tuple[np.ndarray, np.ndarray]], size: int,
                     turns=TURNS, rolls=(0,)) -> list[Candidate]:
        """Views yawed/pitched by ``turns`` around each seed frame (up, forward), every style,
        sensitive detector."""
        out = []
        for up, fwd in seeds:
            up, fwd = self.fixed(up, fwd)
            frame = head_frame(up, fwd)
            for yaw, pitch in turns:
                cam = frame_mesh(self.target.vertices, frame[1], frame[2], yaw_deg=yaw,
                                 pitch_deg=pitch, width=size, height=size)
                out += self.view(cam, f"forward {axis_name(frame[2])} turned {yaw:+.0f}/"
                                      f"{pitch:+.0f} deg", rolls, styles=STYLES,
                                 sensitive=True)
                if out and min(c.fit.residual for c in out) < GOOD_RESIDUAL:
                    return out
        return out

    def refine(self, cand: Candidate, sensitive: bool = False) -> Candidate:
        """Re-render frontally at the candidate's frame, framed on its landmarks, and re-fit
        until the frame settles (or ``REFINE_STEPS``); the candidate's style first."""
        styles = (cand.style,) + tuple(s for s in STYLES if s != cand.style)
        for _ in range(REFINE_STEPS):
            up, fwd = self.fixed(*cand.frame)
            frame = head_frame(up, fwd)
            kw = dict(margin=FOCUS_MARGIN, focus=cand.focus) \
                if len(cand.focus) >= MIN_FIT_POINTS else {}
            cam = frame_mesh(self.target.vertices, frame[1], frame[2], width=SEARCH_SIZE,
                             height=SEARCH_SIZE, **kw)
            new = self.view(cam, f"refined forward {np.round(frame[2], 2).tolist()}",
                            styles=styles if sensitive else styles[:1], sensitive=sensitive)
            if not new:
                break
            best = min(new, key=lambda c: c.fit.score)
            moved = max(_angle(best.frame[0], cand.frame[0]), _angle(best.frame[1], cand.frame[1]))
            cand = best
            if moved < SETTLED_DEG:
                break
        return cand

    def refine_best(self, cands: list[Candidate], sensitive: bool = False) -> Candidate | None:
        """The best (full score) of the ``REFINE_CANDIDATES`` best distinct candidates
        (ranked on their core fit), each refined, in rank order until one fits well."""
        picked: list[Candidate] = []
        for c in sorted(cands, key=lambda c: c.fit.rank):
            if all(max(_angle(c.frame[0], p.frame[0]), _angle(c.frame[1], p.frame[1]))
                   > DISTINCT_DEG for p in picked):
                picked.append(c)
            if len(picked) == REFINE_CANDIDATES:
                break
        refined: list[Candidate] = []
        for c in picked:
            refined.append(self.refine(c, sensitive))
            if refined[-1].fit.residual < GOOD_RESIDUAL:
                break  # a plain head: its best candidate is the face
        return min(refined, key=lambda c: c.fit.score) if refined else None


def _forward_candidates(up: np.ndarray | None, forward: np.ndarray | None) -> list[np.ndarray]:
    if forward is not None:
        return [np.asarray(forward, np.float64) / np.linalg.norm(forward)]
    if up is not None:
        u = np.asarray(up, np.float64) / np.linalg.norm(up)
        fwds = [a for a in SEARCH_AXES if abs(a @ u) < 0.5]
        if len(fwds) < 4:  # up not axis-aligned: sample forwards perpendicular to it
            e = head_frame(u, AXES[np.argmin(np.abs(AXES @ u))])
            fwds = [e[2], -e[2], e[0], -e[0]]
        return fwds
    return list(SEARCH_AXES)


def _upright(forward: np.ndarray) -> np.ndarray:
    """The ``UPRIGHT`` axis a view along ``forward`` starts from."""
    return UPRIGHT[np.argmax(np.abs(UPRIGHT @ forward) < 0.5)]


def _better(a: Candidate | None, b: Candidate | None) -> Candidate | None:
    if a is None or (b is not None and b.fit.score < a.fit.score):
        return b
    return a


def find_orientation(target: RayTarget, detector: FaceDetector, *, up: np.ndarray | None = None,
                     forward: np.ndarray | None = None, size: int = SEARCH_SIZE,
                     **shading) -> Orientation:
    """Search the head's (up, forward); either may be fixed by the caller (the other is then
    searched among the axes perpendicular to it). Phases as in the module docstring; returns
    ``fit=None`` if no candidate worked."""
    search = _Search(target, detector, up, forward, shading)
    good = lambda c: c is not None and c.fit.residual < GOOD_RESIDUAL
    cands = search.axis_views(size)
    best = search.refine_best(cands)
    if not good(best):
        seeds = [c.frame for c in sorted(cands, key=lambda c: c.fit.rank)][:2]
        if best is not None:
            seeds.insert(0, best.frame)
        if seeds:
            turned = search.turned_views(_distinct(seeds), size)
        else:  # nothing anywhere: turn around every axis frame, rolled too
            fwds = _forward_candidates(search.up, search.forward)
            ups = [search.up if search.up is not None else _upright(f) for f in fwds]
            turned = search.turned_views([(u - f * (u @ f), f) for u, f in zip(ups, fwds)], size,
                                         BLIND_TURNS, (0,) if search.up is not None else
                                         (0, 1, 2, 3))
        best = _better(best, search.refine_best(turned, sensitive=True))
    if not good(best):
        small = search.axis_views(2 * size, SMALL_FACE_CROPS, STYLES[:2], sensitive=True)
        best = _better(best, search.refine_best(small, sensitive=True))
    for line in search.tried:
        log.debug("landmark search: %s", line)
    if best is None:
        return Orientation(np.asarray(up if up is not None else [0, 1, 0], np.float64),
                           np.asarray(forward if forward is not None else [0, 0, 1], np.float64),
                           None, search.tried, views=search.views, best_seen=search.best_seen)
    final_up, final_fwd = search.fixed(*best.frame)
    frame = head_frame(*_snap(*head_frame(final_up, final_fwd)[1:]))
    return Orientation(frame[1], frame[2], best.fit, search.tried, best.style, search.views,
                       search.best_seen, best.focus, best.sensitive)


def _distinct(frames: list[tuple[np.ndarray, np.ndarray]]) -> list[tuple[np.ndarray, np.ndarray]]:
    out: list[tuple[np.ndarray, np.ndarray]] = []
    for up, fwd in frames:
        if all(max(_angle(up, u), _angle(fwd, f)) > DISTINCT_DEG for u, f in out):
            out.append((up, fwd))
    return out
