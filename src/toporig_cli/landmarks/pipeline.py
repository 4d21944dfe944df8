"""The whole landmark pipeline: orientation, frontal + side renders, MediaPipe, lifting.

``detect_landmarks`` stages:

1. Frame: the given (up, forward), or ``orient.find_orientation``'s search.
2. Frontal view: the whole mesh framed at ``FRONT_SIZE`` px; if no face is found there, the
   top-centre crops are tried; a face spanning under ``REFRAME_BELOW`` of the image is rendered
   again framed on it.
3. Side views yawed by ``SIDE_YAWS`` degrees, framed on the frontal landmarks, at ``SIDE_SIZE``.
4. Lifting (``lift``): per view, rays through the 2D landmarks give face id + barycentrics on
   the given ``faces``; misses, grazing hits and hits whose depth disagrees with MediaPipe's own
   depth are flagged. Each landmark takes the eligible view that sees it most squarely
   (``lift.combine_views``); its confidence is that view's |cos(ray, triangle normal)|.
5. Checks: at least ``MIN_FOUND`` landmarks, and a template fit residual under
   ``orient.MAX_RESIDUAL``; otherwise LandmarkError says what was tried.

Head height is the mesh's extent along ``up`` (the whole mesh, neck and shoulders included), in
the input's units.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from toporig_cli.errors import LandmarkError
from toporig_cli.landmarks.detect import FaceDetector, shared_detector, template_landmarks
from toporig_cli.landmarks.lift import Lift, combine_views, lift_pixels, side_eligibility
from toporig_cli.landmarks.orient import (MAX_RESIDUAL, SMALL_FACE_CROPS, detect_cropped,
                                          find_orientation, score_landmarks)
from toporig_cli.landmarks.render import (Camera, RayTarget, RenderResult, frame_mesh,
                                          head_frame, render)
from toporig_cli.landmarks.schema import NUM_LANDMARKS, LandmarkSet

if TYPE_CHECKING:
    from toporig_cli.core.asset import Asset
    from toporig_cli.core.weld import WeldedMesh

FRONT_SIZE = 512
REFRAME_BELOW = 0.3
FRONT_MARGIN = 1.5
"""When the face found in the whole-mesh frontal view spans less than REFRAME_BELOW of the
image width, the frontal view is rendered again framed on it (FRONT_MARGIN around the
landmarks). Not done for heads that fill the view: on ICT, re-framing a face that already spans
~40% of the image made rotation agreement slightly worse (median 0.5 -> 0.8 mm)."""
SIDE_SIZE = 320
SIDE_MARGIN = 1.6
"""Framing margin of the side views around the frontal view's landmarks."""
SIDE_YAWS = (35.0, -35.0)
MIN_FOUND = 300
"""Fewer lifted landmarks than this means no usable face."""


@dataclass
class LandmarkDetection:
    """``detect_landmarks`` with its by-products (for previews and diagnostics).

    Attributes:
        landmarks: the LandmarkSet.
        front: the frontal render.
        front_pixels: (478, 2) float64 landmark pixels detected on ``front``.
        tried: description of the orientation candidates tried.
        target: the prepared mesh (for re-rendering, e.g. a sharper preview).
        shading: the colour keyword arguments the renders used.
    """

    landmarks: LandmarkSet
    front: RenderResult
    front_pixels: np.ndarray
    tried: list[str]
    target: RayTarget | None = None
    shading: dict | None = None


def _unit(v, name: str) -> np.ndarray:
    a = np.asarray(v, np.float64).reshape(-1)
    if a.shape != (3,) or not np.isfinite(a).all() or np.linalg.norm(a) < 1e-12:
        raise LandmarkError(f"{name} must be a non-zero 3-vector, got {v!r}")
    return a / np.linalg.norm(a)


def _fail(msg: str, tried: list[str]) -> LandmarkError:
    empty = [t for t in tried if t.endswith("no face")]
    other = [t for t in tried if not t.endswith("no face")]
    parts = []
    if empty:
        found = [re.match(r"forward (\S+) roll (\d+) at (\d+) px", t) for t in empty]
        parts.extend(t for t, m in zip(empty, found) if not m)
        found = [m.groups() for m in found if m]
        if found:
            axes, rolls, sizes = (sorted({g[i] for g in found}, key=key)
                                  for i, key in ((0, str), (1, int), (2, int)))
            crops = any(t.endswith("top crop: no face") for t in empty)
            parts.append(f"no face in {len(empty)} views: forward {'/'.join(axes)}, rolled "
                         f"{'/'.join(rolls)} deg, at {' and '.join(sizes)} px"
                         + (", whole and top-centre crops" if crops else ""))
    parts.extend(other[:6])
    if len(other) > 6:
        parts.append(f"{len(other) - 6} more")
    detail = "; ".join(parts) if parts else "nothing"
    return LandmarkError(f"{msg} (tried: {detail}). Pass --up/--forward to give the head's "
                         "orientation, or --landmarks FILE with landmarks placed by hand")


def detect_landmarks_full(vertices: np.ndarray, faces: np.ndarray, *,
                          up: np.ndarray | None = None, forward: np.ndarray | None = None,
                          vertex_colors: np.ndarray | None = None, uv: np.ndarray | None = None,
                          texture: np.ndarray | None = None,
                          detector: FaceDetector | None = None,
                          side_yaws: tuple[float, ...] = SIDE_YAWS,
                          front_size: int = FRONT_SIZE,
                          side_size: int = SIDE_SIZE) -> LandmarkDetection:
    """``detect_landmarks`` returning the frontal render and 2D detections too."""
    target = RayTarget(vertices, faces)
    det = detector or shared_detector()
    shading = dict(vertex_colors=vertex_colors, uv=uv, texture=texture)
    tried: list[str] = []
    if up is not None:
        up = _unit(up, "up")
    if forward is not None:
        forward = _unit(forward, "forward")
    if up is not None and forward is not None:
        if abs(up @ forward) > 0.99:
            raise LandmarkError("up and forward must not be parallel")
        frame = head_frame(up, forward)
        tried.append(f"given up {np.round(up, 3).tolist()} forward "
                     f"{np.round(forward, 3).tolist()}")
    else:
        orient = find_orientation(target, det, up=up, forward=forward, **shading)
        tried.extend(orient.tried)
        if orient.fit is None:
            raise _fail("no face found in any orientation", tried)
        frame = head_frame(orient.up, orient.forward)
    up_v, fwd_v = frame[1], frame[2]

    cam = frame_mesh(target.vertices, up_v, fwd_v, width=front_size, height=front_size)
    front = render(None, None, cam, target=target, **shading)
    lm = None
    for crop in (None,) + SMALL_FACE_CROPS:
        lm = detect_cropped(det, front.rgb, crop)
        if lm is not None:
            break
    if lm is None:
        raise _fail("no face found in the frontal render", tried + ["frontal view: no face"])
    lifts: list[Lift] = [lift_pixels(target, cam, lm[:, :2], lm[:, 2])]
    yaws = [0.0]
    face_pts = lifts[0].points[lifts[0].valid]
    if len(face_pts) >= MIN_FOUND and np.ptp(lm[:, 0]) < REFRAME_BELOW * front_size:
        # a small face (a bust, a body): a second frontal view framed on the face
        fcam = frame_mesh(target.vertices, up_v, fwd_v, width=front_size, height=front_size,
                          margin=FRONT_MARGIN, focus=face_pts)
        ffront = render(None, None, fcam, target=target, **shading)
        flm = det.detect(ffront.rgb)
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
        slm = det.detect(render(None, None, scam, target=target, **shading).rgb)
        if slm is None:
            continue
        lifts.append(lift_pixels(target, scam, slm[:, :2], slm[:, 2]))
        yaws.append(yaw)
    lift = combine_views(lifts, side_eligibility(template_landmarks(), yaws))
    found = int(lift.valid.sum())
    if found < MIN_FOUND:
        raise _fail(f"only {found} of {NUM_LANDMARKS} landmarks landed on the surface", tried)
    fit = score_landmarks(lift.points)
    if not np.isfinite(fit.score) or fit.residual > MAX_RESIDUAL:
        raise _fail(f"the detected points do not fit a face (residual {fit.residual:.2f})",
                    tried)
    heights = target.vertices @ up_v
    landmarks = LandmarkSet(points=lift.points, face=lift.face.astype(np.int64), bary=lift.bary,
                            confidence=np.clip(lift.cos, 0.0, 1.0), up=up_v, forward=fwd_v,
                            head_height=float(heights.max() - heights.min()))
    return LandmarkDetection(landmarks=landmarks, front=front, front_pixels=lm[:, :2],
                             tried=tried, target=target, shading=shading)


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


def asset_shading(asset: "Asset", welded: "WeldedMesh") -> dict:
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


def preview_image(detection: LandmarkDetection, scale: int = 2) -> np.ndarray:
    """The frontal render (re-rendered at ``scale`` x its size) with the lifted landmarks drawn: green dots
    (brighter = more frontal hit), red crosses at the 2D detections of landmarks not found.
    Returns (H, W, 3) uint8 RGB."""
    import cv2

    cam = detection.front.camera
    if detection.target is not None and scale != 1:
        big = cam.resized(cam.width * scale, cam.height * scale)
        rgb = render(None, None, big, target=detection.target, **(detection.shading or {})).rgb
    else:
        rgb = cv2.resize(detection.front.rgb, None, fx=scale, fy=scale,
                         interpolation=cv2.INTER_LINEAR)
    img = np.ascontiguousarray(rgb[:, :, ::-1])
    lm = detection.landmarks
    pix = detection.front.camera.project(np.nan_to_num(lm.points)) * scale
    for (u, v), ok, conf in zip(pix, lm.valid, lm.confidence):
        if ok and np.isfinite(u) and np.isfinite(v):
            g = int(140 + 115 * conf)
            cv2.circle(img, (int(round(u)), int(round(v))), max(1, scale), (0, g, 0), -1,
                       lineType=cv2.LINE_AA)
    for (u, v) in detection.front_pixels[~lm.valid] * scale:
        cv2.drawMarker(img, (int(round(u)), int(round(v))), (0, 0, 255), cv2.MARKER_CROSS,
                       3 * scale, 1)
    return img[:, :, ::-1].copy()


def landmarks_json_text(landmarks: LandmarkSet) -> str:
    """``LandmarkSet.to_json`` as text with one landmark row per line (easy to edit by hand)."""
    obj = landmarks.to_json()
    parts = []
    for key, val in obj.items():
        if isinstance(val, list) and val and (isinstance(val[0], list) or val[0] is None
                                              or key in ("face", "confidence")):
            rows = ",\n  ".join(json.dumps(r) for r in val)
            parts.append(f" {json.dumps(key)}: [\n  {rows}\n ]")
        else:
            parts.append(f" {json.dumps(key)}: {json.dumps(val)}")
    return "{\n" + ",\n".join(parts) + "\n}\n"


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


def detect_asset_landmarks(asset: "Asset", welded: "WeldedMesh | None" = None, *,
                           up: np.ndarray | None = None, forward: np.ndarray | None = None
                           ) -> LandmarkDetection:
    """``detect_landmarks_full`` on an asset's welded mesh, shaded with its texture or vertex
    colours when it has them; faces/barycentrics index ``welded.faces``."""
    if welded is None:
        from toporig_cli.core.weld import weld

        welded = weld(asset)
    return detect_landmarks_full(welded.vertices, welded.faces, up=up, forward=forward,
                                 **asset_shading(asset, welded))


__all__ = ["Camera", "LandmarkDetection", "asset_shading", "detect_asset_landmarks",
           "detect_landmarks", "detect_landmarks_full", "encode_png",
           "landmarks_json_text", "preview_image"]
