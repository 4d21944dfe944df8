"""Pinhole cameras for the renderer: a head frame from up/forward, and cameras framed on a head.

Camera convention (OpenCV style): camera axes are x right, y down, z along the view direction;
pixel (u, v) has its origin at the top-left corner of the image and pixel centres at
half-integers, so ``project`` and ``rays`` are exact inverses.

Dimension letters: V vertices, N points, H x W pixels.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from toporig_cli.errors import InputError

__all__ = ["Camera", "frame_mesh", "head_frame", "ray_grid"]


@dataclass(frozen=True)
class Camera:
    """A pinhole camera.

    Attributes:
        eye: (3,) float64 camera centre in world coordinates.
        rotation: (3, 3) float64; rows are the camera's x (right), y (down) and z (view
            direction) axes in world coordinates, so ``cam = rotation @ (p - eye)``.
        fov_deg: vertical field of view in degrees.
        width, height: image size in pixels.
    """

    eye: np.ndarray
    rotation: np.ndarray
    fov_deg: float = 20.0
    width: int = 512
    height: int = 512

    @property
    def focal(self) -> float:
        """Focal length in pixels."""
        return 0.5 * self.height / np.tan(np.radians(self.fov_deg) / 2)

    @property
    def forward(self) -> np.ndarray:
        """(3,) the view direction."""
        return self.rotation[2]

    def resized(self, width: int, height: int) -> Camera:
        """The same camera with another image size (same vertical field of view)."""
        return replace(self, width=int(width), height=int(height))

    @staticmethod
    def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray, *, fov_deg: float = 20.0,
                width: int = 512, height: int = 512) -> Camera:
        """A camera at ``eye`` (3,) looking at ``target`` (3,) with ``up`` (3,) pointing up in the
        image."""
        eye = np.asarray(eye, np.float64)
        z = np.asarray(target, np.float64) - eye
        z /= np.linalg.norm(z)
        up = np.asarray(up, np.float64)
        x = np.cross(z, up)
        if np.linalg.norm(x) < 1e-9:
            raise InputError("Camera.look_at: 'up' is parallel to the view direction")
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        return Camera(eye=eye, rotation=np.stack([x, y, z]), fov_deg=float(fov_deg),
                      width=int(width), height=int(height))

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """World points (N, 3) -> camera coordinates (N, 3) (z = depth along the view axis)."""
        return (np.asarray(points, np.float64) - self.eye) @ self.rotation.T

    def project(self, points: np.ndarray) -> np.ndarray:
        """World points (N, 3) -> (N, 2) float64 pixel coordinates (u right, v down); NaN behind
        the camera."""
        cam = self.to_camera(points)
        z = np.where(cam[:, 2] > 1e-12, cam[:, 2], np.nan)
        f = self.focal
        return np.stack([f * cam[:, 0] / z + 0.5 * self.width,
                         f * cam[:, 1] / z + 0.5 * self.height], axis=1)

    def pixel_rays(self, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (N, 2) -> (origins (N, 3), unit directions (N, 3)) in world space."""
        pixels = np.asarray(pixels, np.float64)
        f = self.focal
        d = np.empty((len(pixels), 3))
        d[:, 0] = (pixels[:, 0] - 0.5 * self.width) / f
        d[:, 1] = (pixels[:, 1] - 0.5 * self.height) / f
        d[:, 2] = 1.0
        d /= np.sqrt(np.einsum("nc,nc->n", d, d))[:, None]
        d = d @ self.rotation
        return np.broadcast_to(self.eye, d.shape), d

    def rays(self, width: int | None = None, height: int | None = None
             ) -> tuple[np.ndarray, np.ndarray]:
        """Rays through every pixel centre, row-major: (origins (H*W, 3), directions (H*W, 3))."""
        cam = self if width is None and height is None else self.resized(
            width or self.width, height or self.height)
        d = ray_grid(cam.width, cam.height, round(cam.focal, 9)) @ cam.rotation
        return np.broadcast_to(cam.eye, d.shape), d


@lru_cache(maxsize=16)
def ray_grid(width: int, height: int, focal: float) -> np.ndarray:
    """(H*W, 3) unit ray directions through the pixel centres, in camera axes (read-only)."""
    v, u = np.mgrid[0:height, 0:width]
    d = np.empty((height * width, 3))
    d[:, 0] = (u.ravel() + 0.5 - 0.5 * width) / focal
    d[:, 1] = (v.ravel() + 0.5 - 0.5 * height) / focal
    d[:, 2] = 1.0
    d /= np.sqrt(np.einsum("nc,nc->n", d, d))[:, None]
    d.setflags(write=False)
    return d


def head_frame(up: np.ndarray, forward: np.ndarray) -> np.ndarray:
    """(3, 3) orthonormal rows (left, up, forward) of a head frame; ``forward`` is made
    orthogonal to ``up``. "left" is the subject's left (= image right in a frontal view)."""
    up = np.asarray(up, np.float64) / np.linalg.norm(up)
    fwd = np.asarray(forward, np.float64)
    fwd = fwd - up * (fwd @ up)
    n = np.linalg.norm(fwd)
    if n < 1e-9:
        raise InputError("up and forward must not be parallel")
    fwd /= n
    return np.stack([np.cross(up, fwd), up, fwd])


def frame_mesh(vertices: np.ndarray, up: np.ndarray, forward: np.ndarray, yaw_deg: float = 0.0,
               fov_deg: float = 20.0, *, pitch_deg: float = 0.0, width: int = 512,
               height: int = 512, margin: float = 1.08,
               focus: np.ndarray | None = None) -> Camera:
    """A camera that looks at the head from the front (``forward`` points at the camera), turned
    by ``yaw_deg`` about ``up`` (positive: toward the subject's left) and ``pitch_deg`` (positive:
    from above), placed so every point of ``focus`` (N, 3) (default: all ``vertices`` (V, 3))
    is inside the image with ``margin`` to spare."""
    frame = head_frame(up, forward)
    pts = np.asarray(vertices if focus is None else focus, np.float64)
    if len(pts) > 20000:
        pts = pts[np.linspace(0, len(pts) - 1, 20000).astype(np.int64)]
    local = pts @ frame.T
    center = 0.5 * (local.min(0) + local.max(0))
    yaw, pitch = np.radians(yaw_deg), np.radians(pitch_deg)
    # direction from the head centre to the camera, in head-frame coordinates (left, up, fwd)
    back = np.array([np.sin(yaw) * np.cos(pitch), np.sin(pitch), np.cos(yaw) * np.cos(pitch)])
    z = -back  # view direction
    x = np.cross(z, np.array([0.0, 1.0, 0.0]))
    x = x / np.linalg.norm(x) if np.linalg.norm(x) > 1e-9 else np.array([1.0, 0.0, 0.0])
    y = np.cross(z, x)
    rot_local = np.stack([x, y, z])
    rel = (local - center) @ rot_local.T  # coordinates in camera axes, relative to the centre
    lateral_c = 0.5 * (rel[:, :2].min(0) + rel[:, :2].max(0))
    rel[:, :2] -= lateral_c
    t = np.tan(np.radians(fov_deg) / 2) / margin
    aspect = width / height
    need = np.maximum(np.abs(rel[:, 0]) / (t * aspect), np.abs(rel[:, 1]) / t) - rel[:, 2]
    dist = float(need.max())
    target_local = center + lateral_c @ rot_local[:2]
    eye_local = target_local - z * dist
    return Camera(eye=eye_local @ frame, rotation=rot_local @ frame, fov_deg=float(fov_deg),
                  width=int(width), height=int(height))
