"""The whole landmark pipeline: orientation, frontal + side renders, MediaPipe, lifting.

``detect_landmarks`` stages:

1. Frame: the given (up, forward), or ``orient.find_orientation``'s search.
2. Frontal view: the whole mesh framed at ``FRONT_SIZE`` px, shaded in the style that showed
   the face to the search; if no face is found there, the top-centre crops, the other shading
   styles, the sensitive detector and a view framed on the search's landmarks are tried; a face
   spanning under ``REFRAME_BELOW`` of the image is rendered again framed on it.
3. Side views yawed by ``SIDE_YAWS`` degrees, framed on the frontal landmarks, at ``SIDE_SIZE``.
   A textured or a low-poly head is detected in more looks of every view, and the landmarks
   averaged (``_more_looks``); a low-poly head is rendered smooth (``smooth``).
4. Lifting (``lift``): per view, rays through the 2D landmarks give face id + barycentrics on
   the given ``faces``; misses, grazing hits and hits whose depth disagrees with MediaPipe's own
   depth are flagged. Each landmark takes the eligible view that sees it most squarely
   (``lift.combine_views``); its confidence is that view's |cos(ray, triangle normal)|.
5. Checks: at least ``MIN_FOUND`` landmarks, and a template fit residual under
   ``orient.MAX_RESIDUAL``; otherwise a LandmarkError of one short line (what failed, what to
   do); the views tried go to the debug log and ride on the error (``details``, ``views``).
6. Big eyes (``eye_scale``): a head whose eyeballs are far bigger than a person's is detected
   again, stages 2-5 in the frame found, with its eye regions shrunk to human proportions.

Head height is the mesh's extent along ``up`` (the whole mesh, neck and shoulders included), in
the input's units.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from toporig_cli.errors import LandmarkError
from toporig_cli.landmarks.detect import FaceDetector, shared_detector, template_landmarks
from toporig_cli.landmarks.eye_scale import HUMAN_EYES, human_eyed
from toporig_cli.landmarks.lift import Lift, combine_views, lift_pixels, side_eligibility
from toporig_cli.landmarks.fit import score_landmarks
from toporig_cli.landmarks.orient import (MAX_RESIDUAL, SMALL_FACE_CROPS, detect_cropped,
                                          find_orientation, styled)
from toporig_cli.landmarks.camera import Camera, frame_mesh, head_frame
from toporig_cli.landmarks.render import RayTarget, RenderResult, render, shade
from toporig_cli.landmarks.schema import NUM_LANDMARKS, LandmarkSet
from toporig_cli.landmarks.shading import STYLES

log = logging.getLogger(__name__)

if TYPE_CHECKING:
    from toporig_cli.core.asset import Asset
    from toporig_cli.core.weld import WeldedMesh

FRONT_SIZE = 512
REFRAME_BELOW = 0.3
FRONT_MARGIN = 1.5
"""When the face found in the whole-mesh frontal view spans less than REFRAME_BELOW of the
image width, the frontal view is rendered again framed on it (FRONT_MARGIN around the
landmarks). Not done for heads that fill the view: on ICT, re-framing a face that already spans
~40% of the image made rotation agreement slightly worse (median 0.5 -> 0.8 mm). Nor is a
face detected again on its render warped toward MediaPipe's canonical proportions (a 2D TPS
from the first detection, landmarks mapped back through it): a caricature's tiny jaw or huge
eyes did not come out closer, and every strength measured worse (4 caricature suite cases
2.83 -> 3.27 mm median at half strength, 4.07 at full; 3 axis-aligned 1.78 -> 2.03 / 2.75).
Nor with the warp taken from the eye opening the render shows (the eyeball's pixels, up to 4.8x
the detected eye's area on the huge-eyed caricatures): shrinking each eye to the detected size
and detecting again gave 12 caricature cases 2.76 -> 2.82 mm; snapping the eye contours to the
opening gave 2.96 -> 3.83 mm on the contours themselves (ICT's lid landmarks sit inside the
visible opening). Nor is a per-landmark offset learned on 40 other identities (the detector's
repeated error in the canonical fit's frame) added: on decimated suite heads it gave 2.41 ->
1.95 mm, but on heads decimated another way (vertex clustering, 2.5k vertices) only 3.37 ->
3.25, and their rigs came out no better (8 val identities so coarsened: toporig MAE 0.1121 ->
0.1096 mm ICT topology, 0.0950 -> 0.0954 remeshed); at full resolution 1.74 -> 1.63 mm (axis-aligned)."""
SIDE_SIZE = 320
SIDE_MARGIN = 1.6
"""Framing margin of the side views around the frontal view's landmarks."""
SIDE_YAWS = (35.0, -35.0)
MIN_FOUND = 300
"""Fewer lifted landmarks than this means no usable face."""
LOOKS_AGREE = 0.05
"""Looks whose landmarks lie further apart than this fraction of the face width (median) are
not averaged: the first look's landmarks are kept."""
ALT_STYLE = "key"
"""Every view of a textured or a low-poly head is detected in more looks and the landmarks
averaged (``_more_looks``): painted lips and brows pull MediaPipe's contours off the geometry,
and a faceted surface makes one detection noisy (detection suite, median error: textured 2.43
-> 1.76 mm, decimated 3.31 -> 2.41 mm with ``smooth``). Plain heads keep one look, so their
landmarks (and the template's and ICT's, detected the same way) do not move: a key-light look
averaged in on every head gave caricatures 2.76 -> 2.57 mm but moved ICT's landmarks by
0.67 mm (median). Vertex-coloured heads keep one look too: their colour-free look gained only
0.04-0.08 mm (hair cap, grey, eyeless bust) and moved examples/head.glb's rig."""


@dataclass
class LandmarkDetection:
    """``detect_landmarks`` with its by-products (for previews and diagnostics).

    Attributes:
        landmarks: the LandmarkSet.
        front: the frontal render.
        front_pixels: (478, 2) float64 landmark pixels detected on ``front``.
        tried: description of the views tried and what each showed.
        target: the prepared mesh (for re-rendering, e.g. a sharper preview).
        shading: the colour and style keyword arguments of ``render`` that showed the face.
        views: how many detector runs it took.
    """

    landmarks: LandmarkSet
    front: RenderResult
    front_pixels: np.ndarray
    tried: list[str]
    target: RayTarget | None = None
    shading: dict | None = None
    views: int = 0


def _unit(v, name: str) -> np.ndarray:
    a = np.asarray(v, np.float64).reshape(-1)
    if a.shape != (3,) or not np.isfinite(a).all() or np.linalg.norm(a) < 1e-12:
        raise LandmarkError(f"{name} must be a non-zero 3-vector, got {v!r}")
    return a / np.linalg.norm(a)


HINT = "pass --up/--forward, or --landmarks FILE"


def _fail(what: str, tried: list[str], views: int, hint: str = HINT) -> LandmarkError:
    """One short line saying what failed and what to do; the views tried go to the debug log
    and ride on the error (``details``, ``views``) for the JSON / preview reports."""
    for line in tried:
        log.debug("landmark search: %s", line)
    err = LandmarkError(f"{what}: {hint}")
    err.details = list(tried)
    err.views = views
    return err


def _more_looks(det: FaceDetector, lm: np.ndarray | None, res: RenderResult,
                target: RayTarget, style: str, shading: dict, crop: tuple | None = None
                ) -> tuple[np.ndarray | None, int]:
    """Landmarks ``lm`` (478, 3) detected on ``res`` (in ``style`` and the head's colours)
    averaged with those of other looks at the same render that agree with them (median distance
    under ``LOOKS_AGREE`` of the face width): the colour-free look of a textured head, and
    ``ALT_STYLE`` without colours on a low-poly one (``RayTarget.subdivision``). Other heads
    get ``lm`` back, exactly. Returns (landmarks, detector runs)."""
    if lm is None:
        return lm, 0
    looks = []
    if shading.get("texture") is not None and shading.get("uv") is not None:
        looks.append(shade(res, target, style))
    if target.subdivision is not None:
        looks.append(shade(res, target, ALT_STYLE if style != ALT_STYLE else STYLES[0]))
    found = [lm]
    for rgb in looks:
        other = detect_cropped(det, rgb, crop)
        if other is not None and np.median(np.linalg.norm(other[:, :2] - lm[:, :2], axis=1)) \
                <= LOOKS_AGREE * np.ptp(lm[:, 0]):
            found.append(other)
    return np.mean(found, axis=0), len(looks)


def _detect_front(dets: list, res: RenderResult, target: RayTarget,
                  styles: tuple[str, ...], shading: dict, crops: tuple, tried: list[str]
                  ) -> tuple[np.ndarray | None, str, FaceDetector | None, int]:
    """First detection on a frontal render over detectors (functions giving one, so the
    sensitive one starts only when needed) x styles x crops (``_more_looks``): (landmarks
    (478, 3) or None, style, detector, views tried)."""
    views = 0
    for get in dets:
        det = get()
        for style, rgb in styled(res, target, styles, shading):
            for crop in crops:
                views += 1
                lm = detect_cropped(det, rgb, crop)
                if lm is not None:
                    lm, extra = _more_looks(det, lm, res, target, style, shading, crop)
                    return lm, style, det, views + extra
    tried.append(f"frontal view at {res.camera.width} px: no face in {views} tries")
    return None, styles[0], None, views


def detect_landmarks_full(vertices: np.ndarray, faces: np.ndarray, *,
                          up: np.ndarray | None = None, forward: np.ndarray | None = None,
                          vertex_colors: np.ndarray | None = None, uv: np.ndarray | None = None,
                          texture: np.ndarray | None = None,
                          detector: FaceDetector | None = None,
                          side_yaws: tuple[float, ...] = SIDE_YAWS,
                          front_size: int = FRONT_SIZE,
                          side_size: int = SIDE_SIZE) -> LandmarkDetection:
    """``detect_landmarks`` returning the frontal render and 2D detections too.

    A head with big eyeballs is detected once more in the frame found, with its eye regions
    shrunk to human proportions (``eye_scale``); its landmarks keep their triangles and
    barycentrics, so they sit on the same spots of the input's surface, and the frontal render
    is of that shape."""
    options = dict(vertex_colors=vertex_colors, uv=uv, texture=texture, detector=detector,
                   side_yaws=side_yaws, front_size=front_size, side_size=side_size)
    det = _detect_once(vertices, faces, up=up, forward=forward, **options)
    shrunk = human_eyed(det.target.vertices, det.target.faces, det.landmarks.points)
    if shrunk is None:
        return det
    lm = det.landmarks
    size = f"eyeballs {shrunk[1].ratio / HUMAN_EYES:.2f}x human size"
    try:
        again = _detect_once(shrunk[0], faces, up=lm.up, forward=lm.forward, **options)
    except LandmarkError:
        det.tried.append(f"{size}: no face with the eye regions shrunk; kept the first one")
        return det
    found = again.landmarks.valid
    points = np.full_like(lm.points, np.nan)
    points[found] = np.einsum("lj,ljc->lc", again.landmarks.bary[found],
                              det.target.vertices[det.target.faces[again.landmarks.face[found]]])
    tried = [*det.tried, f"{size}: detected again with the eye regions shrunk to human size",
             *again.tried[1:]]
    return replace(again, landmarks=replace(again.landmarks, points=points,
                                            head_height=lm.head_height),
                   tried=tried, views=det.views + again.views,
                   target=det.target)


def _detect_once(vertices: np.ndarray, faces: np.ndarray, *, up: np.ndarray | None,
                 forward: np.ndarray | None, vertex_colors: np.ndarray | None,
                 uv: np.ndarray | None, texture: np.ndarray | None,
                 detector: FaceDetector | None, side_yaws: tuple[float, ...],
                 front_size: int, side_size: int) -> LandmarkDetection:
    """The stages of the module docstring on one shape of the head."""
    target = RayTarget(vertices, faces, smooth=True)
    det = detector or shared_detector()
    shading = dict(vertex_colors=vertex_colors, uv=uv, texture=texture)
    tried: list[str] = []
    views = 0
    if up is not None:
        up = _unit(up, "up")
    if forward is not None:
        forward = _unit(forward, "forward")
    styles, focus = STYLES, None
    dets = [lambda: det, lambda: shared_detector(sensitive=True)]
    if up is not None and forward is not None:
        if abs(up @ forward) > 0.99:
            raise LandmarkError("up and forward must not be parallel")
        frame = head_frame(up, forward)
        tried.append(f"given up {np.round(up, 3).tolist()} forward "
                     f"{np.round(forward, 3).tolist()}")
        given = "no face found in the frontal view of the given --up/--forward"
    else:
        orient = find_orientation(target, det, up=up, forward=forward, **shading)
        tried.extend(orient.tried)
        views = orient.views
        seen, bound = orient.best_seen
        if orient.fit is None:
            raise _fail(f"no face found (tried {views} views, " + (
                f"best fit {seen:.2f} > {bound:.2f})" if np.isfinite(seen)
                else "none showed a face)"), tried, views)
        if not orient.fit.residual <= MAX_RESIDUAL:
            raise _fail(f"no face found (tried {views} views; best fit "
                        f"{orient.fit.residual:.2f} > {MAX_RESIDUAL:.2f})", tried, views)
        frame = head_frame(orient.up, orient.forward)
        styles = (orient.style,) + tuple(s for s in STYLES if s != orient.style)
        focus = orient.focus
        if orient.sensitive:
            dets = dets[1:]
        given = f"no face found in the frontal view (tried {views} views)"
    up_v, fwd_v = frame[1], frame[2]

    cam = frame_mesh(target.vertices, up_v, fwd_v, width=front_size, height=front_size)
    front = render(None, None, cam, target=target, **shading)
    lm, style, det, n = _detect_front(dets, front, target, styles, shading,
                                      (None,) + SMALL_FACE_CROPS, tried)
    views += n
    if lm is None and focus is not None and len(focus) >= MIN_FOUND:
        # the search saw the face: frame the frontal view on it
        cam = frame_mesh(target.vertices, up_v, fwd_v, width=front_size, height=front_size,
                         margin=FRONT_MARGIN, focus=focus)
        front = render(None, None, cam, target=target, **shading)
        lm, style, det, n = _detect_front(dets, front, target, styles, shading, (None,), tried)
        views += n
    if lm is None:
        raise _fail(given, tried, views)
    front.rgb = front.rgb if style == STYLES[0] else shade(front, target, style, **shading)
    lifts: list[Lift] = [lift_pixels(target, cam, lm[:, :2], lm[:, 2])]
    yaws = [0.0]
    face_pts = lifts[0].points[lifts[0].valid]
    if len(face_pts) >= MIN_FOUND and np.ptp(lm[:, 0]) < REFRAME_BELOW * front_size:
        # a small face (a bust, a body): a second frontal view framed on the face
        fcam = frame_mesh(target.vertices, up_v, fwd_v, width=front_size, height=front_size,
                          margin=FRONT_MARGIN, focus=face_pts)
        ffront = render(None, None, fcam, target=target, style=style, **shading)
        flm, extra = _more_looks(det, det.detect(ffront.rgb), ffront, target, style, shading)
        views += 1 + extra
        if flm is not None:
            flift = lift_pixels(target, fcam, flm[:, :2], flm[:, 2])
            if flift.valid.sum() >= lifts[0].valid.sum() - 5:
                cam, front, lm, lifts = fcam, ffront, flm, [flift]
                face_pts = flift.points[flift.valid]
    for yaw in side_yaws:
        # side views framed on the face found in the frontal view (with context for the
        # detector), so a smaller image gives the same precision
        scam = frame_mesh(target.vertices, up_v, fwd_v, yaw_deg=yaw, width=side_size,
                          height=side_size, margin=SIDE_MARGIN,
                          focus=face_pts if len(face_pts) >= MIN_FOUND else None)
        side = render(None, None, scam, target=target, style=style, **shading)
        slm, extra = _more_looks(det, det.detect(side.rgb), side, target, style, shading)
        views += 1 + extra
        if slm is None:
            continue
        lifts.append(lift_pixels(target, scam, slm[:, :2], slm[:, 2]))
        yaws.append(yaw)
    lift = combine_views(lifts, side_eligibility(template_landmarks(), yaws))
    found = int(lift.valid.sum())
    if found < MIN_FOUND:
        raise _fail(f"only {found} of {NUM_LANDMARKS} landmarks landed on the surface "
                    f"(need {MIN_FOUND})", tried, views)
    fit = score_landmarks(lift.points)
    if not np.isfinite(fit.score) or fit.residual > MAX_RESIDUAL:
        raise _fail(f"no face found (tried {views} views; best fit {fit.residual:.2f} > "
                    f"{MAX_RESIDUAL:.2f})", tried, views)
    heights = target.vertices @ up_v
    landmarks = LandmarkSet(points=lift.points, face=lift.face.astype(np.int64), bary=lift.bary,
                            confidence=np.clip(lift.cos, 0.0, 1.0), up=up_v, forward=fwd_v,
                            head_height=float(heights.max() - heights.min()))
    return LandmarkDetection(landmarks=landmarks, front=front, front_pixels=lm[:, :2],
                             tried=tried, target=target, shading=dict(shading, style=style),
                             views=views)


def detect_landmarks(vertices: np.ndarray, faces: np.ndarray, *, up: np.ndarray | None = None,
                     forward: np.ndarray | None = None, vertex_colors: np.ndarray | None = None,
                     uv: np.ndarray | None = None, texture: np.ndarray | None = None
                     ) -> LandmarkSet:
    """MediaPipe's 478 landmarks on a head mesh.

    Args:
        vertices: (V, 3) positions in any unit and orientation.
        faces: (F, 3) triangles; the result's ``face``/``bary`` index these.
        up, forward: (3,) the head's up and facing directions; searched when not given.
        vertex_colors: optional (V, 3|4) colours; uv (V, 2) + texture (H, W, 3|4) optional.
    Returns:
        LandmarkSet with points on the surface (NaN where not found).
    Raises:
        LandmarkError: when no face is found, saying what was tried.
    """
    return detect_landmarks_full(vertices, faces, up=up, forward=forward,
                                 vertex_colors=vertex_colors, uv=uv, texture=texture).landmarks


def asset_shading(asset: Asset, welded: WeldedMesh) -> dict:
    """Colours for rendering a welded asset: ``vertex_colors`` (V, 4) averaged over split copies
    when any primitive has colours, and the base-colour ``texture`` of the material covering
    most triangles with per-face-corner ``uv`` (F, 3, 2) (NaN on faces of other materials).
    Returns keyword arguments for ``render``/``detect_landmarks``."""
    out: dict = {}
    prims = asset.primitives
    n = len(welded.vertices)
    if any(p.colors is not None for p in prims):
        acc, cnt = np.zeros((n, 4)), np.zeros(n)
        for p, cmap in zip(prims, welded.corner_maps):
            col = p.colors if p.colors is not None else np.broadcast_to(
                np.asarray(asset.materials[p.material].base_color if p.material is not None
                           and p.material < len(asset.materials) else (0.8, 0.8, 0.8, 1.0)),
                (len(cmap), 4))
            for c in range(4):
                acc[:, c] += np.bincount(cmap, col[:, c], n)
            cnt += np.bincount(cmap, minlength=n)
        out["vertex_colors"] = acc / np.maximum(cnt, 1)[:, None]
    textured = [i for i, m in enumerate(asset.materials) if m.texture]
    if textured:
        tris = {i: sum(len(p.triangles) for p in prims if p.material == i and p.uv is not None)
                for i in textured}
        best = max(tris, key=tris.get)
        image = decode_image(asset.materials[best].texture) if tris[best] else None
        if image is not None:
            corners, keep_all = [], []
            for p, cmap in zip(prims, welded.corner_maps):
                f = cmap[p.triangles]
                keep_all.append((f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2]))
                if p.material == best and p.uv is not None:
                    uv = np.c_[p.uv[:, 0], 1.0 - p.uv[:, 1]]  # glTF (v down) -> v up
                    corners.append(uv[p.triangles])
                else:
                    corners.append(np.full((len(p.triangles), 3, 2), np.nan))
            corner_uv = np.concatenate(corners)[np.concatenate(keep_all)]
            if len(corner_uv) == len(welded.faces):
                out["uv"], out["texture"] = corner_uv, image
    return out


def encode_png(rgb: np.ndarray) -> bytes:
    """(H, W, 3) uint8 RGB -> PNG bytes."""
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[:, :, ::-1]))
    if not ok:
        raise LandmarkError("could not encode the preview PNG")
    return buf.tobytes()


def decode_image(data: bytes) -> np.ndarray | None:
    """Encoded PNG/JPEG bytes -> (H, W, 3) uint8 RGB, or None if undecodable."""
    import cv2

    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    return None if img is None else img[:, :, ::-1].copy()


def detect_asset_landmarks(asset: Asset, welded: WeldedMesh | None = None, *,
                           up: np.ndarray | None = None, forward: np.ndarray | None = None
                           ) -> LandmarkDetection:
    """``detect_landmarks_full`` on an asset's welded mesh, shaded with its texture or vertex
    colours when it has them; faces/barycentrics index ``welded.faces``."""
    if welded is None:
        from toporig_cli.core.weld import weld

        welded = weld(asset)
    return detect_landmarks_full(welded.vertices, welded.faces, up=up, forward=forward,
                                 **asset_shading(asset, welded))


__all__ = ["Camera", "LandmarkDetection", "asset_shading", "decode_image",
           "detect_asset_landmarks", "detect_landmarks", "detect_landmarks_full", "encode_png"]
