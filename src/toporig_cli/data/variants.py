"""Mesh variants on ICT topology: which parts are present, neck cut, back of head removed.

Decisions are made on the ICT template (unwarped) positions, so they mean the same thing on
every identity. V is the ICT vertex count, N the variant's, F its triangles.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from toporig_cli.data.ict import ICTModel

PART_GROUPS: dict[str, tuple[str, ...]] = {
    "skin": ("face", "head_neck"),
    "mouth_socket": ("mouth_socket",),
    "eye_sockets": ("eye_sockets",),
    "gums_tongue": ("gums_tongue",),
    "teeth": ("teeth",),
    "eyeballs": ("eyeballs",),
    "eye_extras": ("eye_extras",),
    "eyelashes": ("eyelashes",),
}
"""Parts a variant switches on or off as a whole (``skin`` is always present)."""

GROUP_ID: dict[str, int] = {g: i for i, g in enumerate(PART_GROUPS)}


@dataclass
class VariantSpec:
    """What a variant keeps: part groups, neck cut height and back-of-head cut (template cm)."""

    groups: tuple[str, ...]
    neck_cut_y: float | None = None
    back_cut_z: float | None = None
    params: dict = field(default_factory=dict)

    def describe(self) -> dict:
        return {"groups": list(self.groups), "neck_cut_y": self.neck_cut_y,
                "back_cut_z": self.back_cut_z}


@dataclass
class Variant:
    """A sub-mesh of ICT topology.

    Attributes:
        vertex_ids: (N,) int64 ICT vertex id of each variant vertex (sorted).
        faces: (F, 3) int64 triangles in variant indices (ICT fan triangulation).
        polygons: (P, 4) int64 polygons in variant indices (-1 padded), for quad-aware ops.
        face_ids: (F,) int64 ICT triangle id of each face.
        spec: how it was chosen.
    """

    vertex_ids: np.ndarray
    faces: np.ndarray
    polygons: np.ndarray
    face_ids: np.ndarray
    spec: VariantSpec


def vertex_groups(model: ICTModel) -> np.ndarray:
    """(V,) int64 ``GROUP_ID`` of every ICT vertex."""
    out = np.zeros(model.num_vertices, np.int64)
    for g, parts in PART_GROUPS.items():
        out[model.part_mask(*parts)] = GROUP_ID[g]
    return out


def random_spec(rng: np.random.Generator) -> VariantSpec:
    """Sample which parts are present and where the head is cut."""
    groups = ["skin"]
    if rng.random() < 0.55:
        groups.append("mouth_socket")
        if rng.random() < 0.75:
            groups += ["gums_tongue", "teeth"]
    eyes = rng.random() < 0.55
    if eyes:
        groups.append("eyeballs")
        if rng.random() < 0.3:
            groups.append("eye_extras")
    if eyes or rng.random() < 0.3:
        groups.append("eye_sockets")
    if rng.random() < 0.35:
        groups.append("eyelashes")
    neck = None if rng.random() < 0.3 else float(rng.uniform(-17.0, -9.5))
    back = float(rng.uniform(-5.0, 0.5)) if rng.random() < 0.25 else None
    spec = VariantSpec(groups=tuple(groups), neck_cut_y=neck, back_cut_z=back)
    return spec


def make_variant(model: ICTModel, spec: VariantSpec) -> Variant:
    """Cut the ICT mesh down to ``spec``; unused vertices are dropped, order is kept."""
    groups = vertex_groups(model)
    keep_v = np.isin(groups, [GROUP_ID[g] for g in spec.groups])
    template = model.neutral
    polys = model.polygons
    valid = polys >= 0
    pv = np.where(valid, polys, 0)
    keep_p = np.all(keep_v[pv] | ~valid, axis=1)
    skinlike = np.isin(groups, [GROUP_ID["skin"]])
    centroid = (template[pv] * valid[..., None]).sum(1) / valid.sum(1, keepdims=True)
    if spec.neck_cut_y is not None:
        keep_p &= ~(np.any(skinlike[pv] & valid, axis=1) & (centroid[:, 1] < spec.neck_cut_y))
    if spec.back_cut_z is not None:
        # remove the back of the cranium and neck, never the face itself
        back = np.all(~model.part_mask("narrow_face")[pv] | ~valid, axis=1)
        keep_p &= ~(back & np.any(skinlike[pv], axis=1) & (centroid[:, 2] < spec.back_cut_z))
    keep_t = keep_p[model.triangle_polygon]
    used = np.zeros(model.num_vertices, bool)
    used[model.triangles[keep_t]] = True
    vertex_ids = np.nonzero(used)[0]
    remap = np.full(model.num_vertices, -1, np.int64)
    remap[vertex_ids] = np.arange(len(vertex_ids))
    kept_polys = polys[keep_p]
    local_polys = np.where(kept_polys >= 0, remap[np.where(kept_polys >= 0, kept_polys, 0)], -1)
    return Variant(vertex_ids=vertex_ids, faces=remap[model.triangles[keep_t]],
                   polygons=local_polys, face_ids=np.nonzero(keep_t)[0], spec=spec)


def random_quad_split(polygons: np.ndarray, rng: np.random.Generator,
                      flip_prob: float = 0.5) -> np.ndarray:
    """(P, 4) polygons -> (F, 3) int64 triangles, each quad split along a random diagonal."""
    quad = polygons[:, 3] >= 0
    flip = quad & (rng.random(len(polygons)) < flip_prob)
    a = np.where(flip[:, None], polygons[:, [1, 2, 3]], polygons[:, [0, 1, 2]])
    b = np.where(flip[:, None], polygons[:, [1, 3, 0]], polygons[:, [0, 2, 3]])
    return np.concatenate([a, b[quad]]).astype(np.int64)
