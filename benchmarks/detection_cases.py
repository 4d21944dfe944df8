"""Heads with known landmarks for the detection suite, generated from ICT FaceKit.

Every case is an ICT PCA identity cut, closed, dressed, warped, decimated, coloured or placed
in one way (its class); its answer is ICT's MediaPipe-478 landmark embedding
(``data.fitting.ict_landmark_anchors``) evaluated on the same identity and carried through the
same warp and placement. Nothing here is written to disk. Used by ``detection_suite.py`` and
by ``tests/test_detection.py``.

Dimension letters: V ICT vertices, N a case's vertices, F its triangles, L = 478 landmarks.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from toporig_cli.data.ict import ICTModel, fan_triangulate
from toporig_cli.data.identities import UNITS, Warp, apply_warp
from toporig_cli.data.remesh import RemeshSpec, remesh
from toporig_cli.data.variants import VariantSpec, make_variant

HEAD_PARTS = ("skin", "mouth_socket", "gums_tongue", "teeth", "eye_sockets", "eyeballs")
"""A typical artist's head: skin, inner mouth, eye sockets and eyeballs."""
ANGLES = (15.0, 30.0, 45.0, 60.0)
CLASSES = ("axis-aligned", "eyeless", "bust", "eyeless bust", "hair cap", "hat", "mask",
           "caricature", "cartoon", "decimated", "grey", "textured", "rotated", "units",
           "low-poly caricature turned", "lashes")
"""Case classes; "cartoon" (no human proportions) is the one allowed to fail. "eyeless bust"
(eyeless, shoulders, grey) and "low-poly caricature turned" (caricature, 1.5k-5k faces, turned
30-60 deg about up) are the two failures reported in issue 13. "lashes" keeps ICT's eyelash
cards in front of the lids (separate cards, as most game and scan heads have them)."""
LIPS = [61, 146, 91, 181, 84, 17, 314, 405, 321, 375, 291, 185, 40, 39, 37, 0, 267, 269, 270, 409,
        78, 95, 88, 178, 87, 14, 317, 402, 318, 324, 308, 191, 80, 81, 82, 13, 312, 311, 310,
        415]
BROWS = [276, 283, 282, 295, 285, 300, 293, 334, 296, 336, 46, 53, 52, 65, 55, 70, 63, 105, 66,
         107]
OVAL = [10, 338, 297, 332, 284, 251, 389, 356, 454, 323, 361, 288, 397, 365, 379, 378, 400, 377,
        152, 148, 176, 149, 150, 136, 172, 58, 132, 93, 234, 127, 162, 21, 54, 103, 67, 109]


def landmark_regions() -> dict[str, list[int]]:
    """MediaPipe-478 ids by face region (iris points left out), for per-region errors."""
    from toporig_cli.landmarks.detect import LEFT_EYE_RING, RIGHT_EYE_RING

    out = {"lips": LIPS, "brows": BROWS, "oval": OVAL,
           "eyes": list(RIGHT_EYE_RING) + list(LEFT_EYE_RING)}
    out["rest"] = sorted(set(range(468)) - set(sum(out.values(), [])))
    out["all"] = list(range(468))
    return out


SKIN = np.array([0.86, 0.68, 0.58])
TILES = 7


@dataclass
class Case:
    """One test head.

    Attributes:
        name: unique label; cls: one of ``CLASSES``; identity: index of the base identity.
        vertices: (N, 3) float64; faces: (F, 3) int64.
        truth: (L, 3) ground-truth landmarks in the case's frame (NaN: no answer, e.g. iris).
        to_cm: scale from the case's units to ICT cm; rotation: (3, 3) placement rotation
            (case = to_cm^-1 * rotation @ ict).
        shading: render keyword arguments (vertex_colors / uv + texture).
    """

    name: str
    cls: str
    identity: int
    vertices: np.ndarray
    faces: np.ndarray
    truth: np.ndarray
    to_cm: float = 1.0
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    shading: dict = field(default_factory=dict)

    def to_ict(self, points: np.ndarray) -> np.ndarray:
        """(M, 3) case-frame points -> ICT frame (cm, Y up, +Z forward)."""
        return (points * self.to_cm) @ self.rotation


def sample_neutral(model: ICTModel, rng: np.random.Generator, coeff_scale: float = 0.8
                   ) -> np.ndarray:
    """(V, 3) a random ICT PCA identity (all 100 modes, N(0, coeff_scale))."""
    coeffs = rng.normal(0.0, coeff_scale, model.identity_modes.shape[0])
    return model.neutral + np.tensordot(coeffs, model.identity_modes, axes=1)


def _eyes(model: ICTModel, neutral: np.ndarray) -> np.ndarray:
    """(2, 3) the two eyeball centres (sphere fits) and radii in column 3 -> (2, 4)."""
    lo, hi = model.ranges["eyeballs"]
    pts = neutral[lo:hi + 1]
    out = []
    for side in (pts[pts[:, 0] < 0], pts[pts[:, 0] > 0]):
        # algebraic sphere fit |p|^2 = 2 c.p + (r^2 - |c|^2)
        a = np.c_[2 * side, np.ones(len(side))]
        sol = np.linalg.lstsq(a, (side ** 2).sum(1), rcond=None)[0]
        c = sol[:3]
        out.append(np.r_[c, np.sqrt(sol[3] + c @ c)])
    return np.array(out)


def _part(model: ICTModel, groups: tuple[str, ...], neck_cut_y: float | None = None,
          keep_poly: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """ICT vertex ids (N,) and local triangles (F, 3) of a variant; ``keep_poly`` (P,) bool
    drops further polygons (decided on the template)."""
    var = make_variant(model, VariantSpec(groups=groups, neck_cut_y=neck_cut_y))
    faces, ids = var.faces, var.vertex_ids
    if keep_poly is not None:
        faces = faces[keep_poly[model.triangle_polygon[var.face_ids]]]
        used = np.unique(faces)
        remap = np.full(len(ids), -1, np.int64)
        remap[used] = np.arange(len(used))
        ids, faces = ids[used], remap[faces]
    return ids, faces


def boundary_loops(faces: np.ndarray) -> list[np.ndarray]:
    """Ordered vertex loops of a triangle mesh's border edges."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = np.sort(e, 1)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    border = e[cnt[inv.ravel()] == 1]
    nxt = dict(zip(border[:, 0].tolist(), border[:, 1].tolist()))
    loops, seen = [], set()
    for start in nxt:
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen and v in nxt:
            seen.add(v)
            loop.append(v)
            v = nxt[v]
        loops.append(np.array(loop, np.int64))
    return loops


def close_eyes(vertices: np.ndarray, faces: np.ndarray, eyes: np.ndarray, rings: int = 5
               ) -> tuple[np.ndarray, np.ndarray]:
    """Close each eye opening (the border loop nearest an eye centre) with a sculpted dome:
    concentric rings blending from the lid margin onto the eyeball sphere ``eyes`` (2, 4)."""
    loops = boundary_loops(faces)
    verts, tris = [vertices], [faces]
    n = len(vertices)
    for c in eyes:
        loop = min(loops, key=lambda lp: np.linalg.norm(vertices[lp].mean(0)[:2] - c[:2]))
        rim = vertices[loop]
        m = len(loop)
        ids = [loop]
        for k in range(1, rings + 1):
            t = k / rings
            p = rim + t * (rim.mean(0) - rim) if k < rings else rim.mean(0)[None]
            d = np.clip(c[3] ** 2 - ((p[:, :2] - c[:2]) ** 2).sum(1), 0.0, None)
            w = t * t * (3 - 2 * t)
            p = p.copy()
            p[:, 2] = (1 - w) * p[:, 2] + w * (c[2] + np.sqrt(d) + 0.03)
            verts.append(p)
            ids.append(np.arange(n, n + len(p)))
            n += len(p)
        for a, b in zip(ids[:-1], ids[1:]):
            i = np.arange(m)
            j = (i + 1) % m
            if len(b) == 1:
                tris.append(np.c_[a[i], a[j], np.full(m, b[0])])
            else:
                tris.append(np.r_[np.c_[a[i], a[j], b[j]], np.c_[a[i], b[j], b[i]]])
    return np.concatenate(verts), np.concatenate(tris).astype(np.int64)


def _shoulders(neck_y: float) -> tuple[np.ndarray, np.ndarray]:
    """A chest-and-shoulders ellipsoid overlapping the bottom of the neck (cm)."""
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=4)
    v = np.asarray(s.vertices) * [21.0, 11.0, 12.0] + [0.0, neck_y - 8.0, -2.0]
    return v, np.asarray(s.faces, np.int64)


def _hat(top_y: float) -> tuple[np.ndarray, np.ndarray]:
    """A crown cylinder and a brim disc resting on the head (cm)."""
    import trimesh

    crown = trimesh.creation.cylinder(radius=10.5, height=9.0, sections=48)
    crown.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
    crown.apply_translation([0.0, top_y + 1.0, -0.5])
    brim = trimesh.creation.cylinder(radius=17.0, height=0.5, sections=64)
    brim.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
    brim.apply_translation([0.0, top_y - 3.3, 0.5])
    m = trimesh.util.concatenate([crown, brim])
    return np.asarray(m.vertices), np.asarray(m.faces, np.int64)


def _hair_cap(model: ICTModel, neutral: np.ndarray, rng: np.random.Generator
              ) -> tuple[np.ndarray, np.ndarray]:
    """A shell 0.8-1.5 cm outside the cranium, above the brows and behind the hairline."""
    t = model.neutral
    polys = model.polygons
    valid = polys >= 0
    cen = (t[np.where(valid, polys, 0)] * valid[..., None]).sum(1) / valid.sum(1, keepdims=True)
    hairline = 8.0 + rng.uniform(-1.0, 1.0)
    keep = (cen[:, 1] > hairline - 0.45 * np.clip(6.0 - cen[:, 2], 0, None)) & \
           (cen[:, 1] > 1.0) & (np.abs(cen[:, 0]) < 11.0)
    ids, faces = _part(model, ("skin",), keep_poly=keep)
    v = neutral[ids]
    tri = v[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    vn = np.zeros_like(v)
    for k in range(3):
        np.add.at(vn, faces[:, k], fn)
    vn /= np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-12)
    return v + vn * rng.uniform(0.8, 1.5), faces


def caricature_warp(model: ICTModel, neutral: np.ndarray, rng: np.random.Generator,
                    cartoon: bool = False) -> Warp:
    """Strong feature warps beyond training: huge eyes, tiny jaw, long nose (caricature: one
    or two of them; cartoon: all of them, stronger, plus a big cranium)."""
    lm = neutral[model.landmarks68]
    eyes = lm[36:48].reshape(2, 6, 3).mean(1) - [0.0, 0.0, 0.8]
    y_mouth = float(lm[48:60, 1].mean())
    effects = {
        "eyes": lambda s: [("bulge", {"center": e, "radius": 2.3, "amount": 0.8 * s})
                           for e in eyes],
        "jaw": lambda s: [("widen_below", {"y0": y_mouth + 2.0, "y1": y_mouth - 3.0,
                                           "center_x": 0.0, "factor": 1.0 - 0.3 * s}),
                          ("bulge", {"center": lm[8] - [0.0, 0.0, 1.0], "radius": 2.6,
                                     "amount": -0.4 * s})],
        "nose": lambda s: [("push", {"center": lm[30], "radius": 1.8,
                                     "offset": np.array([0.0, -0.3, 1.6]) * s})],
    }
    ops: list = []
    if cartoon:
        for make in effects.values():
            ops += make(float(rng.uniform(1.3, 1.6)))
        top = np.array([0.0, float(neutral[:, 1].max()) - 6.0, float(lm[:, 2].mean()) - 8.0])
        ops.append(("bulge", {"center": top, "radius": 8.0, "amount": 0.6}))
    else:
        for name in rng.choice(list(effects), size=int(rng.integers(1, 3)), replace=False):
            ops += effects[name](float(rng.uniform(0.7, 1.0)))
    return Warp(ops)


def atlas_uv(model: ICTModel) -> np.ndarray:
    """(T, 2) ICT uvs squeezed into one texture: ICT spreads its parts over UDIM tiles along u
    (0..7), so u / ``TILES``."""
    return model.uv / [TILES, 1.0]


def skin_texture(model: ICTModel, size: int = 384) -> tuple[np.ndarray, np.ndarray]:
    """A painted skin texture on ``atlas_uv`` ((size, TILES * size, 3) uint8: darker lips,
    brows and eye sockets, dark irises on the eyeballs) and the (V, 3) vertex colours it was
    painted from."""
    t = model.neutral
    lm = t[model.landmarks68]
    col = np.tile(SKIN, (len(t), 1))

    def near(points: np.ndarray, r: float) -> np.ndarray:
        d = np.linalg.norm(t[:, None] - points[None], axis=2).min(1)
        return np.exp(-(d / r) ** 2)[:, None]

    lips = 0.5 * near(lm[48:60], 0.45)
    col = col * (1 - lips) + np.array([0.55, 0.2, 0.2]) * lips
    brows = np.concatenate([np.linspace(a, b, 6) for a, b in zip(lm[17:21], lm[18:22])]
                            + [np.linspace(a, b, 6) for a, b in zip(lm[22:26], lm[23:27])])
    col *= 1 - 0.6 * near(brows + [0.0, 0.25, 0.0], 0.4)
    col *= 1 - 0.35 * near(lm[36:48], 0.6)
    lo, hi = model.ranges["eyeballs"]
    eye = np.zeros(len(t), bool)
    eye[lo:hi + 1] = True
    col[eye] = [0.93, 0.92, 0.9]
    for c in _eyes(model, t):
        d = t - c[:3]
        front = d[:, 2] > 0
        r = np.linalg.norm(d[:, :2], axis=1)
        col[eye & front & (r < 0.6)] = [0.3, 0.18, 0.1]
        col[eye & front & (r < 0.28)] = [0.03, 0.03, 0.03]
    import cv2

    corner = atlas_uv(model)[fan_triangulate(model.polygon_uv)[0]]  # (F, 3, 2)
    tri_col = col[model.triangles].mean(1)
    px = np.round(np.c_[corner[..., 0].ravel() * TILES * size,
                        (1.0 - corner[..., 1].ravel()) * size] * 4).astype(np.int32)
    tex = np.full((size, TILES * size, 3), 0.5)
    # parts share UV tiles: the eyeballs, then the skin are drawn last, so they win
    top = model.triangles.max(1)
    order = np.argsort(eye[top] + 2 * (top <= model.ranges["head_neck"][1]), kind="stable")
    for tri, c in zip(px.reshape(-1, 3, 2)[order], tri_col[order]):  # 52k, ~0.5 s
        cv2.fillConvexPoly(tex, tri, c.tolist(), lineType=cv2.LINE_8, shift=2)
    return (np.clip(tex, 0, 1) * 255 + 0.5).astype(np.uint8), col


def rotation_about(axis: str, deg: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler(axis, deg, degrees=True).as_matrix()


class CaseMaker:
    """Builds the cases of every class from one ICT model and its landmark anchors."""

    def __init__(self, model: ICTModel, anchors):
        self.model = model
        self.anchors = anchors
        self._texture: tuple[np.ndarray, np.ndarray] | None = None

    def truth(self, neutral: np.ndarray) -> np.ndarray:
        return self.anchors.evaluate(neutral)

    def head(self, neutral: np.ndarray, groups: tuple[str, ...] = HEAD_PARTS,
             keep_poly: np.ndarray | None = None, neck_cut_y: float | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(vertices (N, 3), faces (F, 3), ICT ids (N,)) of a variant of ``neutral``."""
        ids, faces = _part(self.model, groups, neck_cut_y, keep_poly)
        return neutral[ids], faces, ids

    def make(self, cls: str, identity: int, rng: np.random.Generator, index: int = 0) -> Case:
        """One case of class ``cls`` on identity seed ``identity``; ``index`` picks the
        rotation/unit of the "rotated" and "units" classes."""
        m = self.model
        neutral = sample_neutral(m, np.random.default_rng(identity))
        name = f"{cls} #{identity}"
        shading: dict = {}
        extra: list[tuple[np.ndarray, np.ndarray]] = []
        if cls in ("caricature", "cartoon", "low-poly caricature turned"):
            warp = caricature_warp(m, neutral, rng, cartoon=cls == "cartoon")
            neutral = apply_warp(warp, neutral, np.zeros((0,) + neutral.shape, np.float32))[0]
        truth = self.truth(neutral)
        if cls in ("eyeless", "eyeless bust"):
            v, f, _ = self.head(neutral, ("skin", "mouth_socket", "gums_tongue", "teeth"))
            v, f = close_eyes(v, f, _eyes(m, neutral))
            if cls == "eyeless bust":
                extra.append(_shoulders(float(v[:, 1].min())))
                grey = rng.uniform(0.55, 0.8)
        elif cls == "mask":
            t = m.neutral
            polys = m.polygons
            ok = polys >= 0
            cz = (t[np.where(ok, polys, 0), 2] * ok).sum(1) / ok.sum(1)
            cy = (t[np.where(ok, polys, 0), 1] * ok).sum(1) / ok.sum(1)
            keep = (cz > rng.uniform(0.5, 2.5)) & (cy > -11.0)
            v, f, _ = self.head(neutral, keep_poly=keep)
        else:
            v, f, _ = self.head(neutral, HEAD_PARTS + ("eyelashes",) if cls == "lashes"
                                else HEAD_PARTS)
            if cls == "bust":
                extra.append(_shoulders(float(v[:, 1].min())))
            elif cls == "hat":
                extra.append(_hat(float(v[:, 1].max())))
            elif cls == "hair cap":
                extra.append(_hair_cap(m, neutral, rng))
                hair = rng.uniform(0.05, 0.35) * np.array([1.0, 0.75, 0.5])
                shading["vertex_colors"] = np.r_[np.tile(SKIN, (len(v), 1)),
                                                 np.tile(hair, (len(extra[0][0]), 1))]
            elif cls == "grey":
                shading["vertex_colors"] = np.full((len(v), 3), rng.uniform(0.55, 0.8))
            elif cls == "textured":
                if self._texture is None:
                    self._texture = skin_texture(m)
                corner = fan_triangulate(m.polygon_uv)[0]
                var = make_variant(m, VariantSpec(groups=HEAD_PARTS))
                shading = {"uv": atlas_uv(m)[corner[var.face_ids]], "texture": self._texture[0]}
        for ev, ef in extra:
            f = np.r_[f, ef + len(v)]
            v = np.r_[v, ev]
        if cls == "eyeless bust":
            shading["vertex_colors"] = np.full((len(v), 3), grey)
        if cls in ("decimated", "low-poly caricature turned"):
            target = int(rng.uniform(1500, 5000))
            v, f = remesh(v, f, RemeshSpec("decimate", target // 2))
            name += f" ({len(f)} faces)"
        rot, unit = np.eye(3), "cm"
        if cls == "rotated":
            axis, deg = "xyz"[index % 3], ANGLES[(index // 3) % 4]
            deg = deg if (index // 12) % 2 == 0 else -deg
            unit = ("mm", "cm", "m")[(index + index // 3) % 3]
            rot = rotation_about(axis, deg)
            name += f" {deg:+.0f} deg about {axis.upper()} in {unit}"
        elif cls == "low-poly caricature turned":
            deg = float(rng.uniform(30.0, 60.0) * rng.choice([-1, 1]))
            rot = rotation_about("y", deg)
            name += f" {deg:+.0f} deg about Y"
        elif cls == "units":
            unit = ("mm", "m")[index % 2]
            name += f" in {unit}"
        scale = UNITS[unit]
        return Case(name=name, cls=cls, identity=identity, vertices=v @ rot.T * scale,
                    faces=np.asarray(f, np.int64), truth=truth @ rot.T * scale,
                    to_cm=1.0 / scale, rotation=rot, shading=shading)
