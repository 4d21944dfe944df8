"""CPU ray-cast renderer: embree (trimesh + embreex) first hits give per-pixel depth, normal, face
id and barycentrics; ``shading`` turns them into colours (several lighting styles of one ray
cast, ``shade``).

Dimension letters: V vertices, F triangles, N points, H x W pixels.

Camera convention (OpenCV style): camera axes are x right, y down, z along the view direction;
pixel (u, v) has its origin at the top-left corner of the image and pixel centres at
half-integers, so ``project`` and ``rays`` are exact inverses.

The renderer is generic (landmark detection, previews, contact sheets, error maps): build a
``RayTarget`` once per mesh and render it from many cameras; ``render`` builds one on the fly.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import lru_cache

import numpy as np

from toporig_cli.errors import InputError
from toporig_cli.landmarks.shading import (base_colors, concavity, light, render_heatmap_colors,
                                           sample_texture)
from toporig_cli.landmarks.smooth import SMOOTH_BELOW, Subdivision, loop_subdivide

__all__ = ["DEFAULT_BACKGROUND", "DEFAULT_BASE_COLOR", "Camera", "RayTarget", "RenderResult",
           "frame_mesh", "head_frame", "render", "render_heatmap_colors", "sample_texture",
           "shade"]

DEFAULT_BASE_COLOR = np.array([0.86, 0.70, 0.60])
"""Flat skin tone used when a mesh has neither texture nor vertex colours (RGB in [0, 1])."""
DEFAULT_BACKGROUND = np.array([0.0, 0.0, 0.0])
LUMA = np.array([0.299, 0.587, 0.114])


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
        d = _ray_grid(cam.width, cam.height, round(cam.focal, 9)) @ cam.rotation
        return np.broadcast_to(cam.eye, d.shape), d


@lru_cache(maxsize=16)
def _ray_grid(width: int, height: int, focal: float) -> np.ndarray:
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


class RayTarget:
    """A triangle mesh prepared for ray casting (embree BVH built once, reused per render).

    Args:
        vertices: (V, 3) float positions.
        faces: (F, 3) int triangle indices.
        smooth: render (``render``) a Loop-subdivided stand-in when the mesh has fewer than
            ``smooth.SMOOTH_BELOW`` triangles; its hits are reported on the input triangles,
            and ``intersect`` (landmark lifting) always hits the input surface.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, smooth: bool = False):
        import trimesh
        from trimesh.ray.ray_pyembree import RayMeshIntersector

        self.vertices = np.ascontiguousarray(vertices, np.float64)
        self.faces = np.ascontiguousarray(faces, np.int64)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3:
            raise InputError(f"vertices should have shape (V, 3), got {self.vertices.shape}")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3 or len(self.faces) == 0:
            raise InputError(f"faces should have shape (F, 3) with F > 0, got {self.faces.shape}")
        if self.faces.min() < 0 or self.faces.max() >= len(self.vertices):
            raise InputError("face indices out of range")
        mesh = trimesh.Trimesh(self.vertices, self.faces, process=False, validate=False)
        self._intersector = RayMeshIntersector(mesh)
        self._vertex_normals: np.ndarray | None = None
        self._concavity: np.ndarray | None = None
        self.subdivision: Subdivision | None = None
        self.display = self
        """The surface ``render`` casts rays at: this mesh, or its smooth stand-in."""
        if smooth and len(self.faces) < SMOOTH_BELOW:
            self.subdivision = loop_subdivide(self.vertices, self.faces)
            self.display = RayTarget(self.subdivision.vertices, self.subdivision.faces)

    @property
    def vertex_normals(self) -> np.ndarray:
        """(V, 3) area-weighted unit vertex normals."""
        if self._vertex_normals is None:
            tri = self.vertices[self.faces]
            fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # area-weighted
            vn = np.zeros_like(self.vertices)
            for k in range(3):
                vn += np.stack([np.bincount(self.faces[:, k], fn[:, c], len(self.vertices))
                                for c in range(3)], axis=1)
            n = np.linalg.norm(vn, axis=1, keepdims=True)
            self._vertex_normals = vn / np.where(n > 0, n, 1.0)
        return self._vertex_normals

    def normals_at(self, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """(N, 3) unit vertex normals interpolated at ``bary`` (N, 3) on triangles ``face``
        (N,); the flat triangle normal where they cancel."""
        fidx = self.faces[face]
        n = np.einsum("nk,nkc->nc", bary, self.vertex_normals[fidx])
        norm = np.sqrt(np.einsum("nc,nc->n", n, n))
        bad = norm < 1e-9
        if bad.any():
            tri = self.vertices[fidx[bad]]
            n[bad] = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            norm[bad] = np.linalg.norm(n[bad], axis=1)
        return n / np.maximum(norm, 1e-12)[:, None]

    @property
    def concavity(self) -> np.ndarray:
        """(V,) scale-free concavity (``shading.concavity``), > 0 in hollows."""
        if self._concavity is None:
            self._concavity = concavity(self.vertices, self.faces, self.vertex_normals)
        return self._concavity

    def intersect(self, origins: np.ndarray, directions: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """First hits of rays (N, 3) + (N, 3) unit directions.

        Returns face id (N,) int64 (-1 for a miss), barycentrics (N, 3) float64 (weights of the
        face's three corners; zeros for a miss) and hit points (N, 3) float64 (NaN for a miss).
        """
        hit, fh, bh, ph = self.intersect_hits(origins, directions)
        n = len(directions)
        face = np.full(n, -1, np.int64)
        face[hit] = fh
        bary = np.zeros((n, 3))
        bary[hit] = bh
        points = np.full((n, 3), np.nan)
        points[hit] = ph
        return face, bary, points

    def intersect_hits(self, origins: np.ndarray, directions: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Like ``intersect`` but only for the rays that hit: (ray indices (N_hit,), faces
        (N_hit,), barycentrics (N_hit, 3), points (N_hit, 3))."""
        res = self._intersector._scene.run(np.asarray(origins, np.float32),
                                           np.asarray(directions, np.float32), output=1)
        face = np.asarray(res["primID"])
        hit = np.flatnonzero((face >= 0) & (face < len(self.faces)))
        fh = face[hit].astype(np.int64)
        u = np.asarray(res["u"], np.float64)[hit]
        v = np.asarray(res["v"], np.float64)[hit]
        bh = np.clip(np.stack([1.0 - u - v, u, v], axis=1), 0.0, 1.0)
        bh /= np.maximum(bh.sum(1, keepdims=True), 1e-12)
        ph = np.einsum("nk,nkc->nc", bh, self.vertices[self.faces[fh]])
        return hit, fh, bh, ph


@dataclass
class RenderResult:
    """Per-pixel buffers of one render (H x W). Only the hit pixels are stored; the full-size
    buffers are expanded on first access.

    Attributes:
        rgb: (H, W, 3) uint8 shaded colour.
        camera: the camera (with the rendered size).
        hit: (N_hit,) int64 flat indices (row-major) of the pixels that hit the mesh.
        hit_face: (N_hit,) int64 triangle of each hit pixel.
        hit_bary: (N_hit, 3) float64 barycentrics of each hit.
        hit_depth: (N_hit,) float64 distance along the view axis.
        hit_normal: (N_hit, 3) float64 unit shading normal (world), facing the camera.
    Properties ``depth`` (H, W) (inf where empty), ``normal`` (H, W, 3) (zeros where empty),
    ``face_id`` (H, W) int64 (-1 where empty), ``bary`` (H, W, 3) and ``mask`` (H, W) bool.
    """

    rgb: np.ndarray
    camera: Camera
    hit: np.ndarray
    hit_face: np.ndarray
    hit_bary: np.ndarray
    hit_depth: np.ndarray
    hit_normal: np.ndarray
    _cache: dict = field(default_factory=dict, repr=False)

    def __repr__(self) -> str:
        return (f"RenderResult({self.camera.width}x{self.camera.height}, "
                f"{len(self.hit)} hit pixels)")

    def _full(self, name: str, values: np.ndarray, fill: float) -> np.ndarray:
        if name not in self._cache:
            h, w = self.camera.height, self.camera.width
            out = np.full((h * w,) + values.shape[1:], fill, dtype=values.dtype)
            out[self.hit] = values
            self._cache[name] = out.reshape((h, w) + values.shape[1:])
        return self._cache[name]

    @property
    def depth(self) -> np.ndarray:
        return self._full("depth", self.hit_depth, np.inf)

    @property
    def normal(self) -> np.ndarray:
        return self._full("normal", self.hit_normal, 0.0)

    @property
    def face_id(self) -> np.ndarray:
        return self._full("face_id", self.hit_face, -1)

    @property
    def bary(self) -> np.ndarray:
        return self._full("bary", self.hit_bary, 0.0)

    @property
    def mask(self) -> np.ndarray:
        """(H, W) bool: pixels that hit the mesh."""
        return self.face_id >= 0


def render(vertices: np.ndarray | None, faces: np.ndarray | None, camera: Camera, *,
           width: int | None = None, height: int | None = None,
           vertex_colors: np.ndarray | None = None, uv: np.ndarray | None = None,
           texture: np.ndarray | None = None, target: RayTarget | None = None,
           background: np.ndarray = DEFAULT_BACKGROUND,
           base_color: np.ndarray = DEFAULT_BASE_COLOR, style: str = "headlight"
           ) -> RenderResult:
    """Ray-cast a triangle mesh.

    Args:
        vertices: (V, 3) positions (ignored when ``target`` is given).
        faces: (F, 3) triangles (ignored when ``target`` is given).
        camera: the view; ``width``/``height`` override its image size.
        vertex_colors: optional (V, 3|4) colours, uint8 or float in [0, 1].
        uv: optional texture coordinates (OpenGL convention, v up), per vertex (V, 2) or per
            face corner (F, 3, 2) (NaN: untextured face), used with ``texture`` (Ht, Wt, 3|4)
            uint8 or float, sampled bilinearly.
        target: a prepared ``RayTarget`` to reuse its BVH across renders.
        style: lighting (``shading.STYLES``); the default is ambient + Lambert from a light at
            the camera. ``shade`` gives other styles of the same render.
    Returns:
        RenderResult.
    """
    if target is None:
        target = RayTarget(vertices, faces)
    if width is not None or height is not None:
        camera = camera.resized(width or camera.width, height or camera.height)
    origins, dirs = camera.rays()
    hit, face, bh, points = target.display.intersect_hits(origins, dirs)
    depth = (points - camera.eye) @ camera.forward
    n = target.display.normals_at(face, bh)
    n *= np.where(np.einsum("nc,nc->n", n, dirs[hit]) > 0, -1.0, 1.0)[:, None]  # two-sided
    if target.subdivision is not None:
        face, bh = target.subdivision.to_parent(face, bh)

    res = RenderResult(rgb=np.empty((0, 0, 3), np.uint8), camera=camera, hit=hit,
                       hit_face=face, hit_bary=bh, hit_depth=depth, hit_normal=n)
    res.rgb = shade(res, target, style, vertex_colors=vertex_colors, uv=uv, texture=texture,
                    background=background, base_color=base_color)
    return res


def shade(res: RenderResult, target: RayTarget, style: str = "headlight", *,
          vertex_colors: np.ndarray | None = None, uv: np.ndarray | None = None,
          texture: np.ndarray | None = None, background: np.ndarray = DEFAULT_BACKGROUND,
          base_color: np.ndarray = DEFAULT_BASE_COLOR) -> np.ndarray:
    """(H, W, 3) uint8 image of a render's hits shaded in ``style`` (``shading.STYLES``)
    without casting rays again; colour arguments as for ``render``. The "cavity" style puts
    the colours' brightness on a skin tint (grey sculpts read as skin)."""
    cam = res.camera
    key = ("albedo", vertex_colors is None, texture is None or uv is None)
    color = res._cache.get(key)
    if color is None:
        color = res._cache[key] = base_colors(target.faces, res.hit_face, res.hit_bary,
                                              base_color, vertex_colors, uv, texture)
    hollow = None
    if style == "cavity":
        lum = color @ LUMA / (DEFAULT_BASE_COLOR @ LUMA)
        color = np.clip(lum[:, None] * DEFAULT_BASE_COLOR, 0.0, 1.0)
        hollow = np.einsum("nk,nk->n", res.hit_bary, target.concavity[target.faces[res.hit_face]])
    dirs = _ray_grid(cam.width, cam.height, round(cam.focal, 9))[res.hit] @ cam.rotation
    intensity = light(style, res.hit_normal, dirs, cam.rotation, hollow)
    rgb = np.empty((cam.height * cam.width, 3), np.uint8)
    rgb[:] = np.clip(np.asarray(background, np.float64) * 255.0 + 0.5, 0, 255).astype(np.uint8)
    rgb[res.hit] = np.clip(color * (255.0 * intensity)[:, None] + 0.5, 0, 255).astype(np.uint8)
    return rgb.reshape(cam.height, cam.width, 3)
