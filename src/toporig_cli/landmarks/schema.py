"""LandmarkSet: MediaPipe's 478 face landmarks stored as points plus (face, barycentric) anchors.

Anchors let a landmark follow any deformation of the mesh it was lifted onto
(see ``evaluate_anchors``). A landmark that was occluded or not found has ``face == -1`` and a
NaN point; it is flagged, never invented.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from toporig_cli.errors import InputError

NUM_LANDMARKS = 478
FORMAT = "toporig-landmarks/1"

EYE_CORNERS: dict[str, tuple[int, int]] = {"right": (33, 133), "left": (263, 362)}
"""Outer and inner corner of the subject's right and left eye."""
LID_PAIRS: dict[str, tuple[tuple[int, int], ...]] = {
    "right": ((161, 163), (160, 144), (159, 145), (158, 153), (157, 154)),
    "left": ((388, 390), (387, 373), (386, 374), (385, 380), (384, 381)),
}
"""(upper, lower) eyelid landmarks facing each other across each eye's opening."""


@dataclass
class LandmarkSet:
    """Attributes (L = 478):
        points: (L, 3) float64 world positions, NaN where missing.
        face: (L,) int64 index into the welded mesh's faces, -1 where missing.
        bary: (L, 3) float64 barycentric coordinates in that face (zeros where missing).
        confidence: (L,) float64 in [0, 1] (0 where missing).
        up, forward: (3,) float64 unit vectors of the head's frame in world coordinates.
        head_height: extent of the mesh along ``up``, in the input's units.
    """

    points: np.ndarray
    face: np.ndarray
    bary: np.ndarray
    confidence: np.ndarray
    up: np.ndarray
    forward: np.ndarray
    head_height: float

    @property
    def valid(self) -> np.ndarray:
        """(L,) bool: which landmarks were found."""
        return np.isfinite(self.points).all(axis=1)

    def to_json(self) -> dict:
        def rows(a: np.ndarray) -> list:
            return [None if not np.isfinite(r).all() else [float(x) for x in r] for r in a]

        return {
            "format": FORMAT,
            "points": rows(self.points),
            "face": [int(f) for f in self.face],
            "bary": [[float(x) for x in r] for r in self.bary],
            "confidence": [float(c) for c in self.confidence],
            "up": [float(x) for x in self.up],
            "forward": [float(x) for x in self.forward],
            "head_height": float(self.head_height),
        }


def evaluate_anchors(vertices: np.ndarray, faces: np.ndarray, face: np.ndarray,
                     bary: np.ndarray) -> np.ndarray:
    """Landmark positions on (possibly deformed) vertices (..., V, 3) -> (..., L, 3), NaN where
    ``face == -1``."""
    ok = face >= 0
    tri = faces[np.where(ok, face, 0)]  # (L, 3)
    pts = np.einsum("...lkc,lk->...lc", vertices[..., tri, :], bary)
    return np.where(ok[:, None], pts, np.nan)


def load_landmarks_file(path: Path) -> tuple[np.ndarray, dict]:
    """Read a ``toporig-landmarks/1`` JSON or a plain 478 x 3 list.

    Returns (478, 3) float64 points (NaN where null) and the raw JSON object ({} for a plain
    list), so callers can re-anchor the points onto their own mesh.
    """
    try:
        raw = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: no such landmarks file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: not a landmarks JSON file ({exc})") from None
    obj = raw if isinstance(raw, dict) else {}
    rows = raw.get("points") if isinstance(raw, dict) else raw
    if not isinstance(rows, list) or len(rows) != NUM_LANDMARKS:
        raise InputError(f"{path}: expected {NUM_LANDMARKS} landmark points, found "
                         f"{len(rows) if isinstance(rows, list) else 'none'}")
    points = np.full((NUM_LANDMARKS, 3), np.nan)
    for i, r in enumerate(rows):
        if r is None:
            continue
        if not (isinstance(r, list) and len(r) == 3 and all(isinstance(x, (int, float)) for x in r)):
            raise InputError(f"{path}: landmark {i} is not null or [x, y, z]")
        points[i] = r
    if not np.isfinite(points[np.isfinite(points).all(1)]).all():
        raise InputError(f"{path}: landmark coordinates must be finite")
    return points, obj
