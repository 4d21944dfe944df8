"""What a detection is written as: the landmarks JSON, the preview PNG, and for a failed
search the search log (JSON) and a sheet of the six axis views."""

from __future__ import annotations

import json

import numpy as np

from toporig_cli.errors import LandmarkError
from toporig_cli.landmarks.orient import AXES, axis_name
from toporig_cli.landmarks.pipeline import LandmarkDetection
from toporig_cli.landmarks.camera import frame_mesh, head_frame
from toporig_cli.landmarks.render import RayTarget, render
from toporig_cli.landmarks.schema import LandmarkSet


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


def landmarks_json_text(landmarks: LandmarkSet, search: list[str] | None = None) -> str:
    """``LandmarkSet.to_json`` as text with one landmark row per line (easy to edit by hand);
    ``search``: the views tried, kept under "search"."""
    obj = landmarks.to_json()
    if search is not None:
        obj["search"] = list(search)
    parts = []
    for key, val in obj.items():
        if isinstance(val, list) and val and (isinstance(val[0], list) or val[0] is None
                                              or key in ("face", "confidence", "search")):
            rows = ",\n  ".join(json.dumps(r) for r in val)
            parts.append(f" {json.dumps(key)}: [\n  {rows}\n ]")
        else:
            parts.append(f" {json.dumps(key)}: {json.dumps(val)}")
    return "{\n" + ",\n".join(parts) + "\n}\n"


def search_report(error: LandmarkError) -> str:
    """JSON text ("toporig-landmarks-search/1") of a failed search: the error line, how many
    views were tried and what each showed. Not a landmarks file (it has no points)."""
    return json.dumps({"format": "toporig-landmarks-search/1", "error": str(error),
                       "views": getattr(error, "views", 0),
                       "search": getattr(error, "details", [])}, indent=1) + "\n"


def search_sheet(vertices: np.ndarray, faces: np.ndarray, size: int = 256, **shading
                 ) -> np.ndarray:
    """(2 size, 3 size, 3) uint8 RGB: the six axis views the search starts from (headlight
    shading), each labelled with the --up/--forward that would make it the frontal view; for a
    failure preview."""
    import cv2

    target = RayTarget(vertices, faces)
    tiles = []
    for fwd in AXES:
        up = np.array([0.0, 0.0, 1.0]) if abs(fwd[1]) > 0.5 else np.array([0.0, 1.0, 0.0])
        frame = head_frame(up, fwd)  # Y up, or Z up when looking along Y
        cam = frame_mesh(target.vertices, frame[1], frame[2], width=size, height=size)
        img = np.ascontiguousarray(render(None, None, cam, target=target, **shading).rgb)
        cv2.putText(img, f"--up {axis_name(frame[1])} --forward {axis_name(fwd)}", (6, 18),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 0), 1, cv2.LINE_AA)
        tiles.append(img)
    return np.concatenate([np.concatenate(tiles[:3], 1), np.concatenate(tiles[3:], 1)], 0)


__all__ = ["landmarks_json_text", "preview_image", "search_report", "search_sheet"]
