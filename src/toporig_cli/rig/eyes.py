"""Find the eyes of a head (App. C): group each eye's layers and fit a sphere, or insert an
eyeball where the eye is fused into the face, missing, or an empty socket.

Each eye's layers (sclera, iris, cornea, whatever separate components an asset uses) are
grouped, and a sphere fit gives the rotation centre and radius (``rig.spheres``). An eye fused
into the face surface, or missing, gets an inserted eyeball fitted behind the skin
(``rig.eyeball``). An empty socket is found from the skin's holes or its depth, even where no
eye landmark landed. How the eyes then turn is ``rig.gaze``, and the lids ``rig.lid_follow``.

Dimension letters: V welded vertices, n vertices of one eye, L = 478 landmarks.

Left/right: ``_L`` is the subject's left. The side of an eye is decided geometrically, from the
head axes (subject's left = up x forward; ICT: Y-up, +Z forward, left = +X), never from the
MediaPipe index, so a mirrored detector cannot swap the eyes. The index pairing used to group
the landmarks of one eye is MediaPipe's own (``face_landmarker.py``): iris 468-472 belong to the
eye with corners 33/133 (MediaPipe's "right"), iris 473-477 to the eye with corners 362/263.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from toporig_cli.core.geometry import fit_sphere
from toporig_cli.core.weld import WeldedMesh
from toporig_cli.errors import LandmarkError
from toporig_cli.landmarks.schema import LandmarkSet
from toporig_cli.rig.cavity import EYE_LOOPS, Skin, landmark_loop
from toporig_cli.rig.eyeball import (EYEBALL_RADIUS_PER_EYE_WIDTH, EYEBALL_RADIUS_PER_HOLE_WIDTH,
                                     eye_holes, fit_backing, fit_eyeball,
                                     socket_opening)
from toporig_cli.rig.procedural_mouth import ExtraPrimitive, head_axes

EYE_LANDMARKS: tuple[dict[str, tuple[int, ...]], ...] = (
    {"iris": (468,), "ring": (469, 470, 471, 472), "corners": (33, 133), "lids": (159, 145)},
    {"iris": (473,), "ring": (474, 475, 476, 477), "corners": (362, 263), "lids": (386, 374)},
)
NOSE_TIP = 1

log = logging.getLogger(__name__)

MAX_EYE_DIAG = 3.5
"""An eye's component has a bounding-box diagonal under this many eye widths (the landmarks'):
a whole eyeball as wide as the eye spans 3.46. At 2.5, the huge eyes of caricatures, which the
detector sees 20-25% narrower than they are, were not found: an eyeball was inserted over the
head's own, or the visible outer layer was left out, and the blinks did not close."""
MARGIN_MIN_FOUND = 8
"""Lid-margin landmarks (of 16) that place and size an eye whose corners and iris are lost."""


@dataclass
class Eye:
    """One eye.

    Attributes:
        side: "left" or "right" (the subject's).
        vertices: (n,) int64 welded vertex ids of the eye's layers (empty if inserted).
        components: ids of the welded components grouped into this eye.
        center: (3,) rotation centre.
        radius: eyeball radius.
        iris_center: (3,) neutral iris-centre position p (the iris landmark, or the front of
            the eyeball when it was not found).
        fused: True when no separate eye geometry was found and an eyeball was inserted.
        fit_rms: RMS sphere-fit residual over the inlier vertices (0 for inserted eyes).
        extras: added parts that rotate with the eye (the inserted eyeball, or a sclera
            backing behind a partial eye).
    """

    side: str
    vertices: np.ndarray
    components: tuple[int, ...]
    center: np.ndarray
    radius: float
    iris_center: np.ndarray
    fused: bool = False
    fit_rms: float = 0.0
    extras: list[ExtraPrimitive] = field(default_factory=list)

    @property
    def suffix(self) -> str:
        return "_L" if self.side == "left" else "_R"


def _valid(points: np.ndarray, ids: tuple[int, ...]) -> np.ndarray:
    p = points[list(ids)]
    return p[np.isfinite(p).all(1)]


def find_eyes(mesh: WeldedMesh, landmarks: LandmarkSet,
              source_colors: dict[int, tuple[float, float, float, float]] | None = None
              ) -> list[Eye]:
    """Locate both eyes: group their components, fit the spheres, insert missing eyeballs.

    A welded component joins an eye when it is eyeball-like around that eye's iris landmark:
    it is not the face surface (bbox diagonal under ``MAX_EYE_DIAG`` eye widths), its vertices
    lie at 0.5-1.15 radii (median; max 1.3) from the sphere centre, and it is round about the
    viewing axis (its directions from the centre are centred on that axis within 0.25 and spread
    alike horizontally and vertically, ratio 0.5-2). Lashes (further out), lid-occlusion
    and tear-line strips (elongated across the eye) and the caruncle (off-axis) fail this.
    The sphere is fitted (trimmed least squares) to one component that passes the same test,
    fits a sphere (RMS under 6% of r, r between 0.2 and 1.0 eye widths, the iris point 0.5-1.5
    r from the centre) and covers the iris direction: a whole sphere (one with a back side)
    before a partial one, then the largest radius (the outer sclera/cornea shell).

    Args:
        mesh: the welded world-space mesh.
        landmarks: the head's landmarks (iris 468-477, eye corners 33/133/362/263, lids,
            nose tip 1).
        source_colors: optional {0 or 1: RGBA} iris colour per ``EYE_LANDMARKS`` entry for
            inserted eyeballs (e.g. sampled from the texture at the iris landmarks).
    An eye without a separate eyeball gets one inserted and fitted behind the skin
    (``_inserted_eye``); an eye-sized hole of the skin (``eyeball.eye_holes``) is an eye
    opening even where no eye landmark landed (an empty socket).

    Returns:
        The eyes found, left first; an eye with neither landmarks nor a hole, or where no
        eyeball fits behind the lids, is left out (logged). Raises LandmarkError when no eye
        is left.
    """
    pts = landmarks.points
    left, up, forward = head_axes(landmarks.up, landmarks.forward)
    tree = cKDTree(mesh.vertices) if len(mesh.vertices) else None
    labels = mesh.components
    n_comp = mesh.num_components
    lo = np.full((n_comp, 3), np.inf)
    hi = np.full((n_comp, 3), -np.inf)
    np.minimum.at(lo, labels, mesh.vertices)
    np.maximum.at(hi, labels, mesh.vertices)
    diag = np.linalg.norm(hi - lo, axis=1)

    raw = _landmark_eyes(pts)
    holes = eye_holes(mesh, left, up, forward, pts[landmarks.valid])
    raw = _with_holes(raw, holes)
    if not raw:
        raise LandmarkError("gaze: no eye landmarks (iris 468-477 or corners 33/133/362/263) "
                            "and no eye-sized hole in the skin")
    skin = Skin.of(mesh.vertices, mesh.faces, up, forward) if len(mesh.faces) else None

    eyes = []
    for k, p, opening, width, rim in raw:
        eye_skin = None
        if skin is not None:
            loops = [landmark_loop(pts, EYE_LOOPS[k])] if k is not None else []
            eye_skin = skin.with_openings(loops + [rim])
        eye = None
        if tree is not None and p is not None:
            eye = _eye_from_components(mesh, tree, labels, diag, p, width, forward, up,
                                       eye_skin)
        if eye is None:
            color = (source_colors or {}).get(k) if k is not None else None
            # a hole no wider than the eye's corners is its opening, wherever the iris lands
            eye_hole = len(rim) > 0 and float(np.ptp(rim @ left)) <= width
            if eye_skin is not None and not len(rim):  # an empty socket that is a closed cup
                rim = socket_opening(eye_skin, opening, width, up, forward)
                eye_skin = eye_skin.with_openings(eye_skin.openings + [rim])
            if p is not None and len(rim) and (
                    eye_hole or (p - rim.mean(0)) @ forward < -0.25 * width):
                p = None  # the iris landmark fell into the socket, or onto the hole's rim
            eye = _inserted_eye(eye_skin, p, opening, width, rim, up, forward, color)
        if eye is None:
            log.warning("gaze: no eyeball fits behind the lids near %s: none inserted",
                        np.round(opening, 3).tolist())
            continue
        eyes.append(eye)
    if not eyes:
        raise LandmarkError("gaze: no eyeball fits behind the lids of either eye "
                            "(closed lids or a shallow socket): none inserted")
    _assign_sides(eyes, pts, left)
    return sorted(eyes, key=lambda e: e.side != "left")


def _landmark_eyes(pts: np.ndarray) -> list[tuple]:
    """(entry, iris point or None, opening centre, eye width, rim) per eye with landmarks."""
    raw = []
    for k, spec in enumerate(EYE_LANDMARKS):
        iris = _valid(pts, spec["iris"])
        ring = _valid(pts, spec["ring"])
        corners = pts[list(spec["corners"])]
        contour = _valid(pts, spec["corners"] + spec["lids"])
        margin = _valid(pts, EYE_LOOPS[k])
        p = iris[0] if len(iris) else (ring.mean(0) if len(ring) >= 2 else None)
        if np.isfinite(corners).all():
            width = float(np.linalg.norm(corners[0] - corners[1]))
        elif len(ring) >= 2:
            width = 2.5 * 2 * float(np.linalg.norm(ring - ring.mean(0), axis=1).mean())
        elif len(margin) >= MARGIN_MIN_FOUND:  # corners and iris lost (on an eyeball removed)
            width = float(np.linalg.norm(margin[:, None] - margin[None], axis=2).max())
            contour = margin
        else:
            width = np.nan
        if p is None and len(contour) == 0 or not np.isfinite(width) or width <= 0:
            continue
        opening = contour.mean(0) if len(contour) else p
        raw.append((k, p, opening, width, np.zeros((0, 3))))
    return raw


def _with_holes(raw: list[tuple], holes: list[tuple]) -> list[tuple]:
    """Attach each eye-sized hole of the skin (its rim loop) to the landmark eye it belongs to
    (the eye's opening within a hole width of the hole's centre), or add it as an eye of its
    own."""
    out = list(raw)
    for centre, loop, width in holes:
        near = [i for i, e in enumerate(out) if np.linalg.norm(e[2] - centre) < width]
        if near:
            i = near[0]
            out[i] = out[i][:4] + (loop,)
        else:
            out.append((None, None, centre, width, loop))
    return out


def _eye_from_components(mesh: WeldedMesh, tree: cKDTree, labels: np.ndarray, diag: np.ndarray,
                         p: np.ndarray, width: float, forward: np.ndarray, up: np.ndarray,
                         skin: Skin | None) -> Eye | None:
    near = np.asarray(tree.query_ball_point(p, 0.9 * width), dtype=np.int64)
    if len(near) == 0:
        return None
    cands = [int(c) for c in np.unique(labels[near]) if diag[c] <= MAX_EYE_DIAG * width]
    best = None
    for comp in cands:
        ids = np.flatnonzero(labels == comp)
        if len(ids) < 12:
            continue
        center, radius, rms = fit_sphere(mesh.vertices[ids])
        dist = float(np.linalg.norm(p - center))
        if not (0.2 * width <= radius <= 1.0 * width and rms <= 0.06 * radius
                and 0.5 * radius <= dist <= 1.5 * radius):
            continue
        # It must be round about the viewing axis and cover it (the iris direction): a
        # tear-line strip or caruncle hugging the ball fits a sphere too, but off-axis.
        u = (p - center) / dist
        a, b = _tangent_axes(u, up)
        pts = mesh.vertices[ids]
        dirs = pts - center
        cos = (dirs @ u) / np.maximum(np.linalg.norm(dirs, axis=1), 1e-12)
        if cos.max() < 0.97 or not _is_eye_layer(pts, center, radius, u, a, b):
            continue
        # Prefer whole spheres (with a back side), then the outermost (sclera/cornea shell).
        back = float(cos.min())
        score = (back < -0.5, radius, len(ids))
        if best is None or score > best[0]:
            best = (score, comp, center, radius, rms)
    if best is None:
        return None
    _, primary, center, radius, rms = best
    u = (p - center) / np.linalg.norm(p - center)
    a, b = _tangent_axes(u, up)
    n_faces = np.bincount(labels[mesh.faces[:, 0]], minlength=len(diag))
    grouped = [primary]
    around = np.asarray(tree.query_ball_point(center, 1.3 * radius), dtype=np.int64)
    for comp in np.unique(labels[around]):
        comp = int(comp)
        if comp == primary or diag[comp] > MAX_EYE_DIAG * width or n_faces[comp] < 4:
            continue
        if _is_eye_layer(mesh.vertices[labels == comp], center, radius, u, a, b):
            grouped.append(comp)
    ids = np.flatnonzero(np.isin(labels, grouped))
    eye = Eye(side="", vertices=ids, components=tuple(sorted(grouped)), center=center,
              radius=radius, iris_center=p.copy(), fused=False, fit_rms=rms)
    dirs = mesh.vertices[ids] - center
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    if (dirs @ u).min() > -0.2 and skin is not None:
        # only the front of the eye exists: back it with a sclera, hidden behind the front
        backing = fit_backing(skin, center, radius, u, up)
        if backing is not None:
            eye.extras.append(backing)
    return eye


def _tangent_axes(u: np.ndarray, up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.cross(up, u)
    a = a / np.linalg.norm(a) if np.linalg.norm(a) > 1e-9 else np.cross([1.0, 0, 0], u)
    return a, np.cross(u, a)


def _is_eye_layer(points: np.ndarray, center: np.ndarray, radius: float, u: np.ndarray,
                  a: np.ndarray, b: np.ndarray) -> bool:
    d = np.linalg.norm(points - center, axis=1)
    if np.median(d) < 0.5 * radius or np.median(d) > 1.15 * radius or d.max() > 1.3 * radius:
        return False
    dirs = (points - center) / np.maximum(d, 1e-12)[:, None]
    ta, tb = dirs @ a, dirs @ b
    if abs(ta.mean()) > 0.25 or abs(tb.mean()) > 0.25:
        return False
    sa, sb = ta.std(), tb.std()
    return bool(sb > 0 and 0.5 <= sa / sb <= 2.0)


def _assign_sides(eyes: list[Eye], pts: np.ndarray, left: np.ndarray) -> None:
    nose = pts[NOSE_TIP]
    ref = nose if np.isfinite(nose).all() else np.mean([e.center for e in eyes], axis=0)
    lateral = np.array([float((e.center - ref) @ left) for e in eyes])
    if len(eyes) == 2 and np.sign(lateral[0]) == np.sign(lateral[1]):
        lateral = lateral - lateral.mean()  # nose off-centre: order the two eyes instead
    for e, x in zip(eyes, lateral):
        e.side = "left" if x > 0 else "right"
        for extra in e.extras:
            extra.side = e.side
            extra.name = f"{extra.role}{e.suffix}"


def _inserted_eye(skin: Skin | None, p: np.ndarray | None, opening: np.ndarray, width: float,
                  rim: np.ndarray, up: np.ndarray, forward: np.ndarray, color: tuple | None
                  ) -> Eye | None:
    """An inserted eyeball fitted behind the skin (``eyeball.fit_eyeball``), or None.

    With an iris point (on a fused surface) the ball's front goes just behind it; else, in an
    empty socket (a hole's ``rim`` (M, 3)), at the hole's centre, as large as fits (radius from
    the hole's width, the iris and lid landmarks having fallen in); else at the lid-contour
    centre (the cornea a little in front of the lid margins)."""
    left, _, _ = head_axes(up, forward)
    if p is not None:
        fit = fit_eyeball(skin, p, EYEBALL_RADIUS_PER_EYE_WIDTH * width, up, forward,
                          front_offset=-0.01, iris_color=color)
    elif len(rim):
        hole_width = float(np.ptp(rim @ left))
        fit = fit_eyeball(skin, rim.mean(0), EYEBALL_RADIUS_PER_HOLE_WIDTH * hole_width, up,
                          forward, front_offset=0.0, fill_hole=True, iris_color=color)
    else:
        fit = fit_eyeball(skin, opening, EYEBALL_RADIUS_PER_EYE_WIDTH * width, up, forward,
                          front_offset=0.1, iris_color=color)
    if fit is None:
        return None
    part, center, r = fit
    _, _, f = head_axes(up, forward)
    return Eye(side="", vertices=np.zeros(0, np.int64), components=(), center=center, radius=r,
               iris_center=center + r * f, fused=True, fit_rms=0.0, extras=[part])


def source_iris_colors(shading: dict, faces: np.ndarray, landmarks: LandmarkSet
                       ) -> dict[int, tuple[float, float, float, float]]:
    """The source's iris colour per ``EYE_LANDMARKS`` entry, for ``find_eyes(source_colors=)``.

    Args:
        shading: ``landmarks.pipeline.asset_shading(asset, welded)``: ``vertex_colors`` (V, 4)
            and/or per-corner ``uv`` (F, 3, 2) with ``texture`` (H, W, C).
        faces: (F, 3) welded faces the landmark anchors index.
        landmarks: anchors of the iris ring and centre.
    Returns:
        {entry: RGBA} averaged over the found iris landmarks; entries without colour are absent.
    """
    from toporig_cli.landmarks.render import sample_texture

    out = {}
    for k, spec in enumerate(EYE_LANDMARKS):
        ids = np.asarray(spec["iris"] + spec["ring"])
        ok = landmarks.face[ids] >= 0
        if not ok.any():
            continue
        face, bary = landmarks.face[ids[ok]], landmarks.bary[ids[ok]]
        rgb = None
        if shading.get("texture") is not None and shading.get("uv") is not None:
            uv = np.einsum("nk,nkc->nc", bary, np.asarray(shading["uv"])[face])
            good = np.isfinite(uv).all(1)
            if good.any():
                rgb = sample_texture(shading["texture"], uv[good]).mean(0)
        if rgb is None and shading.get("vertex_colors") is not None:
            vc = np.asarray(shading["vertex_colors"], float)
            vc = vc / 255.0 if vc.max() > 1.0 else vc
            rgb = np.einsum("nk,nkc->nc", bary, vc[faces[face]][..., :3]).mean(0)
        if rgb is not None:
            out[k] = (float(rgb[0]), float(rgb[1]), float(rgb[2]), 1.0)
    return out
