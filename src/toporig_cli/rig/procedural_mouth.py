"""Procedural geometry that the rig adds to an asset: the inner mouth (App. C) and mesh builders.

Everything here is modelled by this project's own code (no ICT or third-party meshes): a
mouth-interior bag, upper and lower dentition with gums, and a tongue, sized and placed from the
lip and jaw landmarks behind the lips, from the mesh builders of ``rig.shapes``, then fitted
behind the skin (``rig.mouth_fit``).

Every added part is an ``ExtraPrimitive`` (defined in ``rig.targets``): a separate component in world space, so the face
surface and its connectivity are never touched. ``ExtraPrimitive.jaw_weight`` tells the rig how a
part moves: 0 = fixed to the upper face (upper teeth, upper gums), 1 = follows the lower jaw
rigidly (lower teeth, lower gums, tongue), in between = blended (the bag's walls).

Dimension letters: N vertices of one part, F its triangles, L = 478 MediaPipe landmarks.

Proportions (all relative to the mouth-corner width W = |lm61 - lm291|; human adults have
W ~ 50 mm, an upper dental arc of ~ 55 mm per side, an inter-molar width of ~ 52 mm and an arch
depth of ~ 45 mm; the ICT head has W = 5.06 cm, molar half-width 2.6-2.8 cm, arch depth 4.6 cm):
arch half-width 0.52 W, arch depth 0.90 W, incisor front 0.14 W behind the inner-lip midpoint,
the occlusal plane at the inner-lip midpoint's height.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from toporig_cli.core.asset import Material
from toporig_cli.core.geometry import vertex_normals
from toporig_cli.core.weld import WeldedMesh
from toporig_cli.errors import LandmarkError
from toporig_cli.landmarks.schema import LandmarkSet
from toporig_cli.rig.cavity import INNER_LIP_LOOP, Skin, landmark_loop, mouth_hole
from toporig_cli.rig.mouth_fit import JawPose, fit_mouth
from toporig_cli.rig.shapes import merge, superellipsoid, sweep_tube, uv_sphere
from toporig_cli.rig.targets import ExtraPrimitive

log = logging.getLogger(__name__)

# MediaPipe indices used to place the mouth.
LIP_CORNERS_OUTER = (61, 291)
LIP_CORNERS_INNER = (78, 308)
LIP_INNER_MID = (13, 14)
LIP_OUTER_MID = (0, 17)
CHIN = 152
NOSE_TIP = 1
JAW_PAIRS = ((58, 288), (172, 397), (132, 361))
"""Left/right jaw-contour pairs that bound the mouth's lateral size."""

TEETH_COLOR = (0.93, 0.90, 0.82, 1.0)
GUM_COLOR = (0.80, 0.42, 0.45, 1.0)
TONGUE_COLOR = (0.78, 0.36, 0.40, 1.0)
BAG_COLOR = (0.30, 0.08, 0.09, 1.0)

ARCH_HALF_WIDTH = 0.52
ARCH_DEPTH = 0.90
INCISOR_BEHIND_LIPS = 0.14

# Per side, from the midline back: width along the arch, crown height, labio-lingual thickness
# (millimetres of a W = 50 mm adult; scaled by W / 50).
_UPPER_TEETH_MM = ((8.5, 10.5, 7.0), (6.5, 9.0, 6.0), (7.5, 10.0, 8.0), (7.0, 8.0, 9.0),
                   (6.5, 7.5, 9.0), (10.0, 7.0, 11.0), (9.0, 6.5, 10.5))
_LOWER_TEETH_MM = ((5.0, 9.0, 6.0), (5.5, 9.5, 6.0), (7.0, 10.0, 7.5), (7.0, 8.0, 8.0),
                   (7.0, 7.5, 8.5), (11.0, 7.0, 10.5), (10.5, 6.5, 10.0))


def _part(name: str, role: str, pos: np.ndarray, tris: np.ndarray, color: tuple,
          jaw_weight: float | np.ndarray) -> ExtraPrimitive:
    colors = np.tile(np.asarray(color, float), (len(pos), 1))
    w = np.broadcast_to(np.asarray(jaw_weight, float), (len(pos),)).copy()
    return ExtraPrimitive(name=name, role=role, positions=pos, triangles=tris,
                          normals=vertex_normals(pos, tris), colors=colors,
                          material=Material(name=name, base_color=tuple(color)), jaw_weight=w)


# ---------------------------------------------------------------------------------------------
# The inner mouth.


@dataclass
class MouthFrame:
    """Where the inner mouth goes, from the landmarks.

    Attributes:
        origin: (3,) the inner-lip midpoint (mean of lm13 and lm14).
        left, up, forward: (3,) orthonormal head axes (left = subject's left = up x forward).
        width: mouth-corner distance W.
        lip_front: how far the outer lips (lm0, lm17) lie in front of ``origin`` along forward.
        chin_depth: how far the chin (lm152) lies below ``origin`` along up (NaN if unknown).
        nose_height: how far the nose tip (lm1) lies above ``origin`` along up (NaN if unknown).
        jaw_half_width: smallest lateral half-width of the jaw contour pairs (NaN if unknown).
    """

    origin: np.ndarray
    left: np.ndarray
    up: np.ndarray
    forward: np.ndarray
    width: float
    lip_front: float
    chin_depth: float
    nose_height: float
    jaw_half_width: float

    def to_world(self, local: np.ndarray) -> np.ndarray:
        """(..., 3) local (left, up, forward) coordinates -> world."""
        axes = np.stack([self.left, self.up, self.forward])
        return self.origin + local @ axes

    def to_local(self, world: np.ndarray) -> np.ndarray:
        """(..., 3) world -> local (left, up, forward) coordinates."""
        axes = np.stack([self.left, self.up, self.forward])
        return (world - self.origin) @ axes.T


def head_axes(up: np.ndarray, forward: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Orthonormal (left, up, forward); ``up`` is kept, ``forward`` is made orthogonal to it.
    Subject's left = up x forward (ICT: Y-up, +Z forward, left = +X)."""
    u = np.asarray(up, float) / np.linalg.norm(up)
    f = np.asarray(forward, float) - (np.dot(forward, u)) * u
    f /= np.linalg.norm(f)
    return np.cross(u, f), u, f


def mouth_frame(landmarks: LandmarkSet, up: np.ndarray | None = None,
                forward: np.ndarray | None = None) -> MouthFrame:
    """The ``MouthFrame`` of a landmark set; raises LandmarkError without lip landmarks."""
    pts = landmarks.points
    left, u, f = head_axes(landmarks.up if up is None else up,
                           landmarks.forward if forward is None else forward)

    def get(*ids: int) -> np.ndarray:
        p = pts[list(ids)]
        return p[np.isfinite(p).all(1)]

    inner = get(*LIP_INNER_MID)
    if len(inner) == 0:
        inner = get(*LIP_CORNERS_INNER)
    if len(inner) == 0:
        raise LandmarkError("inner mouth: no inner-lip landmarks (13, 14, 78, 308) were found")
    origin = inner.mean(0)
    width = np.nan
    for ids, factor in ((LIP_CORNERS_OUTER, 1.0), (LIP_CORNERS_INNER, 1.1)):
        c = pts[list(ids)]
        if np.isfinite(c).all():
            width = factor * float(np.linalg.norm(c[0] - c[1]))
            break
    if not np.isfinite(width) or width <= 0:
        raise LandmarkError("inner mouth: the mouth corners (61, 291 or 78, 308) were not found")
    outer = get(*LIP_OUTER_MID)
    lip_front = float(((outer - origin) @ f).max()) if len(outer) else 0.1 * width
    chin = get(CHIN)
    nose = get(NOSE_TIP)
    halves = [abs(float((pts[a] - pts[b]) @ left)) / 2 for a, b in JAW_PAIRS
              if np.isfinite(pts[[a, b]]).all()]
    return MouthFrame(origin=origin, left=left, up=u, forward=f, width=width,
                      lip_front=max(lip_front, 0.0),
                      chin_depth=float((origin - chin[0]) @ u) if len(chin) else np.nan,
                      nose_height=float((nose[0] - origin) @ u) if len(nose) else np.nan,
                      jaw_half_width=min(halves) if halves else np.nan)


def _arch(half_width: float, depth: float, n: int, s_max: float = 1.0):
    """Parabolic dental arch in the (left, forward) plane, apex at (0, 0), opening backwards.

    Returns s (n,), points (n, 2) as (x, z), unit tangents (n, 2), outward normals (n, 2).
    """
    s = np.linspace(-s_max, s_max, n)
    pts = np.stack([half_width * s, -depth * s ** 2], -1)
    tan = np.stack([np.full(n, half_width), -2 * depth * s], -1)
    tan /= np.linalg.norm(tan, axis=1, keepdims=True)
    normal = np.stack([tan[:, 1], -tan[:, 0]], -1)  # points away from the arch's inside
    normal *= np.sign(normal[:, 1:2] + 1e-12 * (normal[:, 1:2] == 0))  # front normal is +z
    return s, pts, tan, normal


def _arch_point_at_length(half_width: float, depth: float, lengths: np.ndarray):
    """Points/tangents/outward normals at arc lengths (T,) (signed: + = subject's left)."""
    s, pts, tan, normal = _arch(half_width, depth, 801, 1.6)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    arc = np.concatenate([[0], np.cumsum(seg)])
    arc -= np.interp(0.0, s, arc)
    out = [np.stack([np.interp(lengths, arc, a[:, k]) for k in range(2)], -1)
           for a in (pts, tan, normal)]
    return out[0], out[1] / np.linalg.norm(out[1], axis=1, keepdims=True), out[2]


def _dentition(frame: MouthFrame, upper: bool, half_width: float, depth: float, front: float,
               size: float) -> tuple[np.ndarray, ...]:
    """Teeth of one jaw and the local-frame data of its gum tube.

    Returns, in the mouth frame: teeth positions (N, 3), triangles (F, 3), gum centres (S, 3),
    gum half-axes (S, 2) and gum outward normals (S, 2) in the (left, forward) plane.
    ``front`` is the incisors' labial surface along forward; ``size`` = W / 50 mm.
    """
    table = np.asarray(_UPPER_TEETH_MM if upper else _LOWER_TEETH_MM) * size
    widths, heights, thick = table[:, 0], table[:, 1], table[:, 2]
    # Arc length of each tooth's centre per side; the arch depth scales so the last molar ends
    # at the arch's back.
    mid = np.cumsum(widths) - widths / 2
    lengths = np.concatenate([-mid[::-1], mid])
    w_all = np.concatenate([widths[::-1], widths])
    h_all = np.concatenate([heights[::-1], heights])
    t_all = np.concatenate([thick[::-1], thick])
    p2, tan, nrm = _arch_point_at_length(half_width, depth, lengths)
    sign = 1.0 if upper else -1.0
    parts = []
    for k in range(len(lengths)):
        box, tris = superellipsoid(np.array([w_all[k] * 0.48, h_all[k] / 2, t_all[k] / 2]), 0.5)
        # local tooth axes: x along the arch tangent, y up, z outward normal
        ex = np.array([tan[k, 0], 0.0, tan[k, 1]])
        ez = np.array([nrm[k, 0], 0.0, nrm[k, 1]])
        ey = np.array([0.0, 1.0, 0.0])
        c2 = p2[k] - nrm[k] * t_all[k] / 2  # labial surface on the arch, centre behind it
        center = np.array([c2[0], sign * h_all[k] / 2, front + c2[1]])
        parts.append((center + box @ np.stack([ex, ey, ez]), tris))
    pos, tris = merge(parts)
    # Gum tube: along the same arch, over the roots, slightly beyond the last molars.
    total = mid[-1] + widths[-1] / 2
    g_len = np.linspace(-total * 1.02, total * 1.02, 41)
    g2, _, gn = _arch_point_at_length(half_width, depth, g_len)
    g_thick = np.interp(np.abs(g_len), mid, thick) * 0.62
    g_height = np.full(len(g_len), 0.13 * frame.width)
    crown = np.interp(np.abs(g_len), mid, heights)
    gum_y = sign * (crown * 0.85 + g_height * 0.55)
    c2 = g2 - gn * (np.interp(np.abs(g_len), mid, thick) / 2)[:, None]
    centers = np.stack([c2[:, 0], gum_y, front + c2[:, 1]], -1)
    return pos, tris, centers, np.stack([g_thick, g_height], -1), gn


def build_inner_mouth(landmarks: LandmarkSet, up: np.ndarray | None = None,
                      forward: np.ndarray | None = None, scale: float = 1.0, *,
                      skin: WeldedMesh | None = None,
                      jaw_poses: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]] = ()
                      ) -> list[ExtraPrimitive]:
    """Procedural inner mouth behind the lips: bag, upper/lower teeth and gums, tongue.

    Args:
        landmarks: the head's landmarks (lips 13, 14, 61, 291, 78, 308, 0, 17; chin 152; nose 1;
            jaw pairs 58/288, 172/397, 132/361 where present).
        up, forward: (3,) head axes (default: the landmark set's).
        scale: multiplier on the landmark-derived size (1 = the proportions in the module doc).
        skin: the welded head the landmarks are anchored on; when given, the parts are fitted
            behind it (``rig.mouth_fit``): only the opening between the lips may show them.
        jaw_poses: (skin deltas (V, 3), jaw rotation (3, 3), translation (3,)) of each jaw
            control at weight 1, checked too (needs ``skin``).
    Returns:
        Six ExtraPrimitives in world space: mouth_bag, gums_upper, teeth_upper, gums_lower,
        teeth_lower, tongue (the bag may be trimmed, or gone when all of it would show).
        Raises LandmarkError when the lips were not found, or when nothing fits behind them.
    """
    fr = mouth_frame(landmarks, up, forward)
    W = fr.width * float(scale)
    size = W / 50.0
    half = ARCH_HALF_WIDTH * W
    if np.isfinite(fr.jaw_half_width):
        half = min(half, 0.8 * fr.jaw_half_width)
    depth = ARCH_DEPTH * W
    front = -INCISOR_BEHIND_LIPS * W
    vert_room = 0.75 * fr.chin_depth if np.isfinite(fr.chin_depth) else np.inf
    if np.isfinite(fr.nose_height):
        vert_room = min(vert_room, 0.75 * fr.nose_height)
    # Shrink the vertical sizes if the chin or nose is close (teeth+gum reach ~0.33 W).
    vscale = float(min(1.0, vert_room / (0.33 * W))) if np.isfinite(vert_room) else 1.0

    parts: list[ExtraPrimitive] = []
    out = {}
    for upper in (True, False):
        jaw = "upper" if upper else "lower"
        a = half if upper else half * 0.94
        d = depth if upper else depth * 0.95
        fz = front if upper else front - 0.03 * W  # overjet: lower incisors behind the upper
        tpos, ttris, gc, gax, gn = _dentition(fr, upper, a, d, fz, size)
        tpos[:, 1] *= vscale
        gc[:, 1] *= vscale
        gax[:, 1] *= vscale
        frames = np.stack([np.stack([gn[:, 0], np.zeros(len(gn)), gn[:, 1]], -1),
                           np.tile([0.0, 1.0, 0.0], (len(gn), 1))], 1)
        gpos, gtris = sweep_tube(gc, frames, gax)
        out[jaw] = (tpos, ttris, gpos, gtris)
    # Tongue: a flattened ellipsoid inside the lower arch, its top below the lower incisal edge.
    t_semi = np.array([0.72 * half * 0.94, 0.11 * W * vscale, 0.55 * depth * 0.95])
    t_center = np.array([0.0, -0.07 * W * vscale - t_semi[1], front - 0.05 * W - t_semi[2]])
    sph, stris = uv_sphere(12, 20)
    tongue = t_center + sph[:, [0, 1, 2]] * t_semi
    tongue[:, 1] = np.maximum(tongue[:, 1], t_center[1] - 0.6 * t_semi[1])  # flat underside
    # Bag: an ellipsoidal cup open towards the lips, enclosing teeth, gums and tongue. It
    # narrows towards its opening (to 70% wide, 75% high) and its sides bend back like the
    # lips do (z -= 0.8 x^2 / W), so its front stays inside the cheeks and behind the lips.
    rim = -0.05 * W
    rim_z = 0.35  # the opening: unit-sphere z above this is cut away
    b_semi = np.array([half + 0.12 * W, 0.42 * W * vscale, 0.75 * depth + 0.15 * W])
    b_center = np.array([0.0, 0.0, rim - rim_z * b_semi[2]])
    bag, btris = uv_sphere(18, 28)  # poles on +-Z, so the +Z cap is the opening
    bag, bag_tris = _open_cap(bag, btris, bag[:, 2] < rim_z)
    t = (bag[:, 2] + 1.0) / (1.0 + rim_z)
    taper = np.stack([1 - 0.30 * t ** 2, 1 - 0.25 * t ** 2, np.ones_like(t)], -1)
    bag_pos = b_center + bag * b_semi * taper
    bag_pos[:, 2] -= 0.8 * bag_pos[:, 0] ** 2 / W
    bag_tris = bag_tris[:, ::-1]  # seen from inside: normals point into the mouth
    bag_w = _smoothstep((0.12 * W - bag_pos[:, 1]) / (0.24 * W))

    def world(p: np.ndarray) -> np.ndarray:
        return fr.to_world(p)

    parts.append(_part("mouth_bag", "mouth_bag", world(bag_pos), bag_tris, BAG_COLOR, bag_w))
    for jaw, w in (("upper", 0.0), ("lower", 1.0)):
        tpos, ttris, gpos, gtris = out[jaw]
        parts.append(_part(f"gums_{jaw}", f"gums_{jaw}", world(gpos), gtris, GUM_COLOR, w))
        parts.append(_part(f"teeth_{jaw}", f"teeth_{jaw}", world(tpos), ttris, TEETH_COLOR, w))
    parts.append(_part("tongue", "tongue", world(tongue), stris, TONGUE_COLOR, 1.0))
    if skin is None or len(skin.faces) == 0:
        return parts
    return _fitted(parts, fr, landmarks, skin, jaw_poses)


def _fitted(parts: list[ExtraPrimitive], fr: MouthFrame, landmarks: LandmarkSet,
            mesh: WeldedMesh, jaw_poses: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]]
            ) -> list[ExtraPrimitive]:
    """``mouth_fit.fit_mouth`` against the skin at neutral and at each jaw pose; the openings
    are the inner-lip loop (landmarks, moved with the skin) and the rim of a hole between the
    lips where the surface has one."""
    from toporig_cli.landmarks.schema import evaluate_anchors

    loop = list(INNER_LIP_LOOP)
    face, bary = landmarks.face[loop], landmarks.bary[loop]
    rim = mouth_hole(mesh.vertices, mesh.faces, mesh.components, fr.origin, fr.width, fr.left)

    def skin_at(delta: np.ndarray | None) -> Skin:
        if delta is None:
            return Skin.of(mesh.vertices, mesh.faces, fr.up, fr.forward,
                           [landmark_loop(landmarks.points, INNER_LIP_LOOP), mesh.vertices[rim]])
        v = mesh.vertices + delta
        lips = evaluate_anchors(v, mesh.faces, face, bary) if (face >= 0).all() else []
        return Skin.of(v, mesh.faces, fr.up, fr.forward, [lips, v[rim]])

    poses = [JawPose(skin_at(np.asarray(d, float)), np.asarray(r, float), np.asarray(t, float))
             for d, r, t in jaw_poses]
    fit = fit_mouth(parts, skin_at(None), poses, fr.origin, fr.forward, fr.width)
    if not fit.parts:
        raise LandmarkError(f"inner mouth: {fit.note}")
    log.info("inner mouth: %s", fit.note)
    return fit.parts


def _open_cap(pos: np.ndarray, tris: np.ndarray, keep: np.ndarray):
    """Drop the vertices not in ``keep`` (N,) bool and every triangle that used them."""
    tmask = keep[tris].all(1)
    new_index = np.cumsum(keep) - 1
    return pos[keep], new_index[tris[tmask]]


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)
