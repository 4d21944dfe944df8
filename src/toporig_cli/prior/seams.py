"""Seams between closely separated surfaces (upper/lower lip, upper/lower eyelid) and the side
labels that keep correspondences from crossing them.

Dimension letters: P points, L landmarks.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from scipy.spatial import cKDTree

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


def densify(poly: np.ndarray, steps: int = 6) -> np.ndarray:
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
        curve = densify(mid)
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
            near |= cKDTree(densify(mid)).query(points)[0] < radius[name]
    return near
