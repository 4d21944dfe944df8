"""Lift 2D landmarks onto the surface: pixel -> camera ray -> first hit (face id, barycentrics).

A landmark whose ray misses the mesh, hits it at a grazing angle, or hits at a depth that
disagrees with MediaPipe's own relative depth estimate (an occluder in front, or a gap to a
surface far behind; ``depth_outliers``) is flagged (face -1, NaN point, confidence 0), never
invented.

Multi-view combination (``combine_views``): the frontal view is eligible for every landmark; a
view yawed toward the subject's left (right) is eligible only for landmarks on that half of the
template face (template |x| > ``SIDE_MARGIN`` cm), where it sees the surface more squarely. Of the
eligible views where the ray hit, each landmark takes the one whose hit is most frontal
(largest |cos| between the ray and the triangle normal); that cosine is its confidence. Picking
one view (rather than averaging) keeps every landmark exactly on a triangle of the input mesh.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toporig_cli.landmarks.camera import Camera
from toporig_cli.landmarks.render import RayTarget

GRAZING_COS = 0.08
"""Hits whose |cos(ray, normal)| is below this are treated as misses."""
SIDE_MARGIN = 1.0
"""Template |x| (cm) beyond which a landmark belongs to one side of the face."""
OCCLUSION_FRACTION = 0.25
"""Depth disagreement with MediaPipe's own depth (fraction of the face width) that flags a
hit as occluded."""


@dataclass
class Lift:
    """One view's lifted landmarks (L of them).

    Attributes:
        face: (L,) int64 triangle index, -1 where missed.
        bary: (L, 3) float64 barycentrics (zeros where missed).
        points: (L, 3) float64 hit points (NaN where missed).
        cos: (L,) float64 |cos| between ray and triangle normal (0 where missed).
    """

    face: np.ndarray
    bary: np.ndarray
    points: np.ndarray
    cos: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        return self.face >= 0


def depth_outliers(camera: Camera, points: np.ndarray, mp_depth: np.ndarray) -> np.ndarray:
    """(L,) bool: hits whose camera depth disagrees with MediaPipe's own relative depth
    ``mp_depth`` (L,) by more than ``OCCLUSION_FRACTION`` of the face width, after a robust
    affine fit depth ~ a + b * mp_depth. Catches rays stopped by an occluder (hair, a hat brim)
    or passing through a gap to a surface far behind."""
    ok = np.isfinite(points).all(1) & np.isfinite(mp_depth)
    out = np.zeros(len(points), bool)
    if ok.sum() < 50:
        return out
    cam = camera.to_camera(points[ok])
    width = float(np.ptp(cam[:, 0]))
    z, m = cam[:, 2], mp_depth[ok]
    inl = np.ones(len(z), bool)
    for _ in range(3):  # least squares, then refit on inliers
        a_mat = np.c_[np.ones(inl.sum()), m[inl]]
        coef = np.linalg.lstsq(a_mat, z[inl], rcond=None)[0]
        res = z - (coef[0] + coef[1] * m)
        inl = np.abs(res) < max(3.0 * np.median(np.abs(res[inl])), 0.02 * width)
    out[np.flatnonzero(ok)] = np.abs(res) > OCCLUSION_FRACTION * width
    return out


def lift_pixels(target: RayTarget, camera: Camera, pixels: np.ndarray,
                mp_depth: np.ndarray | None = None) -> Lift:
    """Cast rays through ``pixels`` (L, 2) of ``camera`` onto ``target``; with MediaPipe's
    relative depths ``mp_depth`` (L,), hits inconsistent with them are flagged too
    (``depth_outliers``)."""
    pixels = np.asarray(pixels, np.float64)
    ok = np.isfinite(pixels).all(1)
    origins, dirs = camera.pixel_rays(np.where(ok[:, None], pixels, 0.0))
    face, bary, points = target.intersect(origins, dirs)
    face = np.where(ok, face, -1)
    hit = face >= 0
    tri = target.vertices[target.faces[np.where(hit, face, 0)]]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    cos = np.abs(np.einsum("nc,nc->n", n, dirs))
    keep = hit & (cos >= GRAZING_COS)
    if mp_depth is not None:
        keep &= ~depth_outliers(camera, np.where(keep[:, None], points, np.nan),
                                np.asarray(mp_depth, np.float64))
    return Lift(face=np.where(keep, face, -1),
                bary=np.where(keep[:, None], bary, 0.0),
                points=np.where(keep[:, None], points, np.nan),
                cos=np.where(keep, cos, 0.0))


def side_eligibility(template: np.ndarray, yaws_deg: list[float]) -> np.ndarray:
    """(K, L) bool: which views (yaw angles, positive toward the subject's left) may serve which
    landmarks, from the template's x (+X = subject's left)."""
    x = np.asarray(template)[:, 0]
    rows = []
    for yaw in yaws_deg:
        if abs(yaw) < 1e-6:
            rows.append(np.ones(len(x), bool))
        else:
            rows.append(np.sign(yaw) * x > SIDE_MARGIN)
    return np.stack(rows)


def combine_views(lifts: list[Lift], eligible: np.ndarray) -> Lift:
    """Per landmark, the eligible view (``eligible`` (K, L) bool) with the most frontal hit."""
    cos = np.stack([lf.cos for lf in lifts])  # (K, L)
    cos = np.where(eligible & np.stack([lf.valid for lf in lifts]), cos, -1.0)
    best = cos.argmax(0)
    idx = np.arange(cos.shape[1])
    face = np.stack([lf.face for lf in lifts])[best, idx]
    found = cos[best, idx] > 0
    return Lift(face=np.where(found, face, -1),
                bary=np.where(found[:, None], np.stack([lf.bary for lf in lifts])[best, idx], 0.0),
                points=np.where(found[:, None],
                                np.stack([lf.points for lf in lifts])[best, idx], np.nan),
                cos=np.where(found, cos[best, idx], 0.0))
