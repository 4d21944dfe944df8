"""CPU ray-cast renderer: embree (embreex) first hits give per-pixel depth, normal, face
id and barycentrics; ``shading`` turns them into colours (several lighting styles of one ray
cast, ``shade``).

Dimension letters: V vertices, F triangles, N points, H x W pixels.

Cameras (``Camera``, ``frame_mesh``, ``head_frame``) are in ``landmarks.camera``.

The renderer is generic (landmark detection, previews, contact sheets, error maps): build a
``RayTarget`` once per mesh and render it from many cameras; ``render`` builds one on the fly.
RayTargets of the same mesh share one BVH (``shared_intersector``).
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from toporig_cli.errors import InputError
from toporig_cli.landmarks.camera import Camera, ray_grid
from toporig_cli.landmarks.shading import (base_colors, concavity, light, render_heatmap_colors,
                                           sample_texture)
from toporig_cli.landmarks.smooth import SMOOTH_BELOW, Subdivision, loop_subdivide

__all__ = ["DEFAULT_BACKGROUND", "DEFAULT_BASE_COLOR", "RayTarget", "RenderResult", "render",
           "render_heatmap_colors", "sample_texture", "shade"]

DEFAULT_BASE_COLOR = np.array([0.86, 0.70, 0.60])
"""Flat skin tone used when a mesh has neither texture nor vertex colours (RGB in [0, 1])."""
DEFAULT_BACKGROUND = np.array([0.0, 0.0, 0.0])
LUMA = np.array([0.299, 0.587, 0.114])


SHARED_BVHS = 2
"""BVHs kept for reuse: the rig casts rays at the neutral head for its landmarks, its eyes and
its inner mouth (0.18 s per build on a 100k-face head)."""
_bvhs: OrderedDict[bytes, object] = OrderedDict()
_bvhs_lock = threading.Lock()


class EmbreeScene:
    """An embree BVH of one triangle mesh (embreex), built on the first query, in a frame
    shifted to the mesh's lower corner and scaled to a 100-unit diagonal, as trimesh's embree
    intersector does for float32 precision (and without importing trimesh: 0.8 s)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        self.vertices, self.faces = vertices, faces
        self._scene = None
        self._lock = threading.Lock()

    def _build(self):
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        with self._lock:
            if self._scene is None:
                referenced = np.zeros(len(self.vertices), bool)
                referenced[self.faces.ravel()] = True
                used = self.vertices[referenced]
                diagonal = float((np.ptp(used, axis=0) ** 2).sum() ** 0.5)
                self.origin = self.vertices.min(axis=0)
                self.scale = 100.0 / diagonal if diagonal > 1e-12 else 100.0
                # only the vertices in faces go in: embreex's copy costs per vertex (40 ms for
                # a 50k-vertex array under a thousand triangles)
                local = (np.cumsum(referenced) - 1).astype(np.int32)
                scene = rtcore_scene.EmbreeScene()
                TriangleMesh(scene=scene,
                             vertices=((used - self.origin) * self.scale).astype(np.float32),
                             indices=local[self.faces])
                self._scene = scene
        return self._scene

    def run(self, origins: np.ndarray, directions: np.ndarray, **kwargs):
        """embree's query (``rtcore_scene.EmbreeScene.run``) on rays in the mesh's frame."""
        scene = self._scene if self._scene is not None else self._build()
        shifted = (np.asarray(origins, np.float64) - self.origin) * self.scale
        return scene.run(shifted.astype(np.float32), np.asarray(directions, np.float32),
                         **kwargs)


def shared_intersector(vertices: np.ndarray, faces: np.ndarray) -> EmbreeScene:
    """The embree scene of a mesh, the same object for meshes of equal contents among the
    last ``SHARED_BVHS`` asked for (the BVH is built on its first ray cast)."""
    digest = hashlib.blake2b(vertices.tobytes(), digest_size=20)
    digest.update(faces.tobytes())
    key = digest.digest() + np.array([len(vertices), len(faces)], np.int64).tobytes()
    with _bvhs_lock:
        found = _bvhs.pop(key, None)
        if found is None:
            found = EmbreeScene(vertices, faces)
        _bvhs[key] = found
        while len(_bvhs) > SHARED_BVHS:
            _bvhs.popitem(last=False)
    return found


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
        self.vertices = np.ascontiguousarray(vertices, np.float64)
        self.faces = np.ascontiguousarray(faces, np.int64)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3:
            raise InputError(f"vertices should have shape (V, 3), got {self.vertices.shape}")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3 or len(self.faces) == 0:
            raise InputError(f"faces should have shape (F, 3) with F > 0, got {self.faces.shape}")
        if self.faces.min() < 0 or self.faces.max() >= len(self.vertices):
            raise InputError("face indices out of range")
        self._intersector = shared_intersector(self.vertices, self.faces)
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

    def occluded(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """(N,) bool: rays (N, 3) + (N, 3) unit directions that hit the mesh anywhere (embree's
        occlusion query: it stops at any hit and reports nothing else)."""
        res = self._intersector.run(np.asarray(origins, np.float32),
                                           np.asarray(directions, np.float32), query="OCCLUDED")
        return np.asarray(res) >= 0

    def intersect_hits(self, origins: np.ndarray, directions: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Like ``intersect`` but only for the rays that hit: (ray indices (N_hit,), faces
        (N_hit,), barycentrics (N_hit, 3), points (N_hit, 3))."""
        res = self._intersector.run(np.asarray(origins, np.float32),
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
    dirs = ray_grid(cam.width, cam.height, round(cam.focal, 9))[res.hit] @ cam.rotation
    intensity = light(style, res.hit_normal, dirs, cam.rotation, hollow)
    rgb = np.empty((cam.height * cam.width, 3), np.uint8)
    rgb[:] = np.clip(np.asarray(background, np.float64) * 255.0 + 0.5, 0, 255).astype(np.uint8)
    rgb[res.hit] = np.clip(color * (255.0 * intensity)[:, None] + 0.5, 0, 255).astype(np.uint8)
    return rgb.reshape(cam.height, cam.width, 3)
