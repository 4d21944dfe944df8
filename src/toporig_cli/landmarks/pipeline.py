"""The whole landmark pipeline: orientation, frontal + side renders, MediaPipe, lifting.

``detect_landmarks`` renders the head frontally in its (given or searched) frame at
``FRONT_SIZE`` pixels, plus views yawed by ``SIDE_YAWS`` degrees so jaw-line and cheek landmarks
are lifted from the view that sees them most squarely (see ``lift.combine_views``). Landmark
faces/barycentrics index the given ``faces``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toporig_cli.errors import LandmarkError
from toporig_cli.landmarks.detect import FaceDetector, shared_detector, template_landmarks
from toporig_cli.landmarks.lift import Lift, combine_views, lift_pixels, side_eligibility
from toporig_cli.landmarks.orient import find_orientation, score_landmarks
from toporig_cli.landmarks.render import (Camera, RayTarget, RenderResult, frame_mesh,
                                          head_frame, render)
from toporig_cli.landmarks.schema import NUM_LANDMARKS, LandmarkSet

FRONT_SIZE = 512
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
    """

    landmarks: LandmarkSet
    front: RenderResult
    front_pixels: np.ndarray
    tried: list[str]


def _unit(v, name: str) -> np.ndarray:
    a = np.asarray(v, np.float64).reshape(-1)
    if a.shape != (3,) or not np.isfinite(a).all() or np.linalg.norm(a) < 1e-12:
        raise LandmarkError(f"{name} must be a non-zero 3-vector, got {v!r}")
    return a / np.linalg.norm(a)


def _fail(msg: str, tried: list[str]) -> LandmarkError:
    detail = "; ".join(tried[:24]) if tried else "nothing"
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
    lm = det.detect(front.rgb)
    if lm is None:
        raise _fail("no face found in the frontal render", tried + ["frontal view: no face"])
    lifts: list[Lift] = [lift_pixels(target, cam, lm[:, :2])]
    yaws = [0.0]
    face_pts = lifts[0].points[lifts[0].valid]
    for yaw in side_yaws:
        # side views framed on the face found in the frontal view (with context for the
        # detector), so a smaller image gives the same precision
        scam = frame_mesh(target.vertices, up_v, fwd_v, yaw_deg=yaw, width=side_size,
                          height=side_size, margin=SIDE_MARGIN,
                          focus=face_pts if len(face_pts) >= MIN_FOUND else None)
        slm = det.detect(render(None, None, scam, target=target, **shading).rgb)
        if slm is None:
            continue
        lifts.append(lift_pixels(target, scam, slm[:, :2]))
        yaws.append(yaw)
    lift = combine_views(lifts, side_eligibility(template_landmarks(), yaws))
    found = int(lift.valid.sum())
    if found < MIN_FOUND:
        raise _fail(f"only {found} of {NUM_LANDMARKS} landmarks landed on the surface", tried)
    fit = score_landmarks(lift.points)
    if not np.isfinite(fit.score) or fit.residual > 0.5:
        raise _fail(f"the detected points do not fit a face (residual {fit.residual:.2f})",
                    tried)
    heights = target.vertices @ up_v
    landmarks = LandmarkSet(points=lift.points, face=lift.face.astype(np.int64), bary=lift.bary,
                            confidence=np.clip(lift.cos, 0.0, 1.0), up=up_v, forward=fwd_v,
                            head_height=float(heights.max() - heights.min()))
    return LandmarkDetection(landmarks=landmarks, front=front, front_pixels=lm[:, :2],
                             tried=tried)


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


__all__ = ["Camera", "LandmarkDetection", "detect_landmarks", "detect_landmarks_full"]
