"""Inserted eyeballs: built with an iris texture, fitted behind the skin, placed from the holes.

An eye fused into the face (a sculpt, closed lids) or missing (an empty socket) gets a new
eyeball. It must not change the neutral look: the ball is the largest one, front-most, that no
viewer sees in front of the skin except through the eye opening (``rig.cavity``); when none
fits, none is inserted. An empty socket with no eye landmarks is found from the holes of the
skin (``eye_holes``): boundary loops of eye size in the upper face.

The ball is a UV sphere with its pole along the view axis. Its texture coordinates are the
azimuthal-equidistant map of that pole (uv = 0.5 + polar / 2 pi (cos, sin) azimuth), so the
iris and pupil are discs in the middle of a small procedural texture, and the sphere needs no
UV seam (the back pole's fan lies in the texture's sclera corners).

Dimension letters: N vertices of the ball, M points of a loop, V/F welded skin.
"""

from __future__ import annotations

import io

import numpy as np

from toporig_cli.core.asset import Material
from toporig_cli.core.weld import WeldedMesh
from toporig_cli.rig.cavity import Skin, boundary_loops, sample_points
from toporig_cli.core.geometry import vertex_normals
from toporig_cli.rig.procedural_mouth import ExtraPrimitive, head_axes
from toporig_cli.rig.shapes import uv_sphere

EYEBALL_RADIUS_PER_EYE_WIDTH = 0.45
"""Inserted eyeball radius / eye-corner distance. Adults: eyeball radius ~12 mm, palpebral
fissure ~27-30 mm, so 0.40-0.45 (ICT's own eyes measure 1.50 cm against 68-landmark corners
2.69 cm apart = 0.56, its corner landmarks sit inside the canthi)."""
EYEBALL_RADIUS_PER_HOLE_WIDTH = 0.60
"""Eyeball radius / lateral width of an empty socket's hole (ICT: 1.575 cm ball, 2.40 cm hole
= 0.66); the fit shrinks it where the socket is smaller."""

SCLERA_COLOR = (0.93, 0.91, 0.88, 1.0)
IRIS_COLOR = (0.35, 0.25, 0.15, 1.0)
PUPIL_COLOR = (0.02, 0.02, 0.02, 1.0)
IRIS_ANGLE_DEG = 33.0  # iris half-angle seen from the eyeball centre (11.7 mm iris, 12 mm ball)
PUPIL_ANGLE_DEG = 12.0
TEXTURE_SIZE = 256

FIT_RADII = (1.1, 1.0, 0.9, 0.8, 0.7, 0.6)
"""Radii tried, as multiples of the nominal one (largest first; 1.1 only for an empty socket,
to fill its hole)."""
FIT_MARGIN = 1.03
"""The fit tests a ball this much larger than the one inserted: the skin may cut between the
tested points (vertices and triangle centroids)."""
FIT_SETBACK = tuple(np.round(np.arange(0.0, 0.61, 0.05), 2))
"""How far the ball's front is set back from its nominal place, in radii."""


def iris_texture(iris_color: tuple = IRIS_COLOR, size: int = TEXTURE_SIZE) -> bytes:
    """A PNG of the azimuthal map: sclera, an iris disc with a darker limbal ring and radial
    streaks, and a pupil."""
    from PIL import Image

    v, u = np.mgrid[0:size, 0:size]
    x, y = (u + 0.5) / size - 0.5, (v + 0.5) / size - 0.5
    polar = np.degrees(np.hypot(x, y) * 2 * np.pi)  # uv radius 0.5 = 180 deg
    ang = np.arctan2(y, x)
    img = np.tile(np.asarray(SCLERA_COLOR[:3]), (size, size, 1))
    iris = np.asarray(iris_color[:3], float)
    rel = polar / IRIS_ANGLE_DEG
    streak = 1.0 + 0.12 * np.sin(40 * ang) * (rel > 0.4)
    shade = np.clip((1.15 - 0.45 * rel ** 4) * streak, 0, 1.3)[..., None]
    img = np.where((polar <= IRIS_ANGLE_DEG)[..., None], np.clip(iris * shade, 0, 1), img)
    img[polar <= PUPIL_ANGLE_DEG] = PUPIL_COLOR[:3]
    buf = io.BytesIO()
    Image.fromarray((img * 255 + 0.5).astype(np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


def eyeball_mesh(center: np.ndarray, radius: float, view: np.ndarray, up: np.ndarray,
                 iris_color: tuple = IRIS_COLOR, iris: bool = True,
                 sclera_color: tuple = SCLERA_COLOR, n_lat: int = 24, n_lon: int = 32
                 ) -> ExtraPrimitive:
    """A UV-sphere eyeball (N = (n_lat - 1) n_lon + 2) whose pole looks along ``view``.

    With ``iris``: the texture (``iris_texture``: sclera, iris cap of half-angle
    ``IRIS_ANGLE_DEG``, pupil) on the azimuthal uv map and a white material, no vertex colours
    (glTF viewers multiply them into the texture). Without: a plain sclera in vertex colours
    (the backing behind a partial eye)."""
    unit, tris = uv_sphere(n_lat, n_lon)
    w = np.asarray(view, float) / np.linalg.norm(view)
    x = np.cross(up, w)
    x = x / np.linalg.norm(x) if np.linalg.norm(x) > 1e-9 else np.cross([1.0, 0, 0], w)
    y = np.cross(w, x)
    pos = np.asarray(center, float) + radius * unit @ np.stack([x, y, w])
    if not iris:
        return ExtraPrimitive(name="eyeball", role="eyeball", positions=pos, triangles=tris,
                              normals=vertex_normals(pos, tris),
                              colors=np.tile(np.asarray(sclera_color, float), (len(unit), 1)),
                              material=Material(name="eyeball", base_color=tuple(sclera_color)))
    polar = np.arccos(np.clip(unit[:, 2], -1, 1))
    azimuth = np.arctan2(unit[:, 1], unit[:, 0])
    rho = polar / (2 * np.pi)
    # glTF uv (v down): the eye's +y (up) is the texture's top half
    uv = np.c_[0.5 + rho * np.cos(azimuth), 0.5 - rho * np.sin(azimuth)]
    return ExtraPrimitive(name="eyeball", role="eyeball", positions=pos, triangles=tris,
                          normals=vertex_normals(pos, tris), uv=uv,
                          texture=iris_texture(iris_color), texture_mime="image/png",
                          material=Material(name="eyeball", base_color=(1.0, 1.0, 1.0, 1.0)))


def fit_eyeball(skin: Skin | None, anchor: np.ndarray, radius: float, up: np.ndarray,
                forward: np.ndarray, *, front_offset: float = -0.01, fill_hole: bool = False,
                iris_color: tuple | None = None
                ) -> tuple[ExtraPrimitive, np.ndarray, float] | None:
    """The largest, front-most eyeball behind ``anchor`` that the skin hides outside its
    openings.

    Args:
        skin: the occluding skin with the eye's openings; None places the nominal ball.
        anchor: (3,) where the ball's front goes nominally (an iris point on the surface, the
            centre of the lid contour or of a socket's hole).
        radius: nominal radius.
        front_offset: nominal front position relative to the anchor along forward, in radii
            (-0.01: just behind a fused surface; +0.1: a cornea in front of the lid margins).
        fill_hole: try radii above the nominal one first (an empty socket's hole).
    Returns:
        (ball, centre (3,), radius), or None when no candidate (``FIT_RADII`` x
        ``FIT_SETBACK``) is hidden.
    """
    _, u_axis, f = head_axes(up, forward)
    color = iris_color or IRIS_COLOR
    radii = FIT_RADII if fill_hole else tuple(s for s in FIT_RADII if s <= 1.0)
    unit, tris = uv_sphere(24, 32)
    probe = FIT_MARGIN * sample_points(unit, tris)
    for scale in radii if skin is not None else (1.0,):
        r = scale * float(radius)
        for back in FIT_SETBACK if skin is not None else (0.0,):
            center = np.asarray(anchor, float) + (front_offset - back) * r * f - r * f
            probe_pts = center + r * _frame(probe, f, u_axis)
            if skin is None or not skin.exposed(probe_pts, True).any():
                return eyeball_mesh(center, r, f, u_axis, color), center, r
    return None


def _frame(unit: np.ndarray, w: np.ndarray, up: np.ndarray) -> np.ndarray:
    x = np.cross(up, w)
    x /= np.linalg.norm(x)
    return unit @ np.stack([x, np.cross(w, x), w])


def fit_backing(skin: Skin, center: np.ndarray, radius: float, view: np.ndarray,
                up: np.ndarray) -> ExtraPrimitive | None:
    """A plain sclera behind a partial eye (only its front exists), shrunk until hidden."""
    for scale in (0.97, 0.93, 0.89, 0.85, 0.8):
        ball = eyeball_mesh(center, scale * radius, view, up, SCLERA_COLOR, iris=False)
        if not skin.exposed(sample_points(ball.positions, ball.triangles), True).any():
            ball.role, ball.name = "sclera_backing", "sclera_backing"
            return ball
    return None


# ---------------------------------------------------------------------------------------------
# Holes of the skin.


def eye_holes(mesh: WeldedMesh, left: np.ndarray, up: np.ndarray, forward: np.ndarray,
              face_points: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Holes of the skin that look like empty eye sockets, at most one per side.

    A boundary loop of the face surface (the largest welded component; lashes and occlusion
    strips have rims too) qualifies when it is 0.04-0.25 face sizes wide (the larger extent, up or
    across, of the found landmarks ``face_points`` (N, 3)), wider than tall, above their
    centre and off the midline by more than half its width; per side the widest is kept.

    Returns (centre (3,), rim loop (M, 3) in order, lateral width) per hole.
    """
    if len(face_points) < 3:
        return []
    size = max(float(np.ptp(face_points @ up)), float(np.ptp(face_points @ left)))
    mid = face_points.mean(0)
    face_comp = np.argmax(np.bincount(mesh.components))
    best: dict[int, tuple] = {}
    for ids in boundary_loops(mesh.faces):
        if mesh.components[ids[0]] != face_comp:
            continue
        p = mesh.vertices[ids]
        c = p.mean(0)
        lat, vert = p @ left, p @ up
        w, h = float(np.ptp(lat)), float(np.ptp(vert))
        off = float((c - mid) @ left)
        if not (0.04 * size <= w <= 0.25 * size and 0.1 * w < h < w):
            continue
        if (c - mid) @ up <= 0 or abs(off) <= 0.5 * w:
            continue
        side = int(np.sign(off))
        if side not in best or w > best[side][2]:
            best[side] = (c, p, w)
    return list(best.values())


SOCKET_GRID = 64
SOCKET_DEPTH = 0.25
"""A socket's floor lies at least this many eye widths behind the skin around it."""
SOCKET_STEP = 0.15
"""The socket's rim is a jump in depth between neighbouring rays of more than this many eye
widths (the grid's rays are 1/32 of an eye width apart; skin slopes change far less)."""


def socket_opening(skin: Skin, anchor: np.ndarray, width: float, up: np.ndarray,
                   forward: np.ndarray) -> np.ndarray:
    """The rim (M, 3) of an empty socket that is a closed cup (no hole in the surface), from
    the skin's depth seen from the front, or (0, 3).

    Rays along -forward on a grid of 2 x 1.5 eye widths about ``anchor`` (the lid-contour
    centre) find the surface. From the ray at the anchor, the opening grows over neighbours
    without a jump in depth (``SOCKET_STEP``); it is a socket when it stays off the grid's
    border and its median lies ``SOCKET_DEPTH`` behind the border's. The contour of the rays
    just outside it, where they meet the lid margins, is the rim."""
    import cv2

    left, u, f = head_axes(up, forward)
    n = SOCKET_GRID
    gx, gy = np.meshgrid(np.linspace(-1.0, 1.0, n) * width, np.linspace(0.75, -0.75, n) * width)
    plane = np.asarray(anchor, float) + gx[..., None] * left + gy[..., None] * u
    origins = (plane + 3.0 * width * f).reshape(-1, 3)
    hit, _, _, points = skin.target.intersect_hits(origins, np.broadcast_to(-f, origins.shape))
    if len(hit) < n * n // 2:
        return np.zeros((0, 3))
    depth = np.full(n * n, np.nan)
    depth[hit] = (points - np.asarray(anchor, float)) @ f
    depth = np.nan_to_num(depth, nan=float(np.nanmin(depth)) - 10 * width).reshape(n, n)
    mask = np.zeros((n + 2, n + 2), np.uint8)
    step = SOCKET_STEP * width
    cv2.floodFill(depth.astype(np.float32), mask, (n // 2, n // 2), 0.0, step, step,
                  4 | cv2.FLOODFILL_MASK_ONLY | (1 << 8))
    region = mask[1:-1, 1:-1].astype(bool)
    border = np.concatenate([depth[0], depth[-1], depth[:, 0], depth[:, -1]])
    if (region[0].any() or region[-1].any() or region[:, 0].any() or region[:, -1].any()
            or np.median(depth[region]) > np.median(border) - SOCKET_DEPTH * width):
        return np.zeros((0, 3))
    # the rim runs through the first rays outside the opening (on the lid margins)
    grown = cv2.dilate(region.astype(np.uint8), np.ones((3, 3), np.uint8))
    contours, _ = cv2.findContours(grown, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    ring = max(contours, key=len)[:, 0]  # (M, 2) as (column, row)
    if len(ring) < 8:
        return np.zeros((0, 3))
    return plane[ring[:, 1], ring[:, 0]] + depth[ring[:, 1], ring[:, 0], None] * f
