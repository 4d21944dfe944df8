"""Regenerate the example heads (fixed seeds): the project's own output, never an ICT file.

    python examples/make_example.py            # writes examples/head.{obj,glb,ply}, cartoon.glb

head: a random ICT PCA identity (seed 7) + a mild stylizing warp (``data.identities``), skin
(face + head/neck + eye sockets) and one ball per eye, isotropically remeshed with pymeshlab
(``data.remesh``) to ~20k faces, vertex-coloured (skin tone; white sclera, brown iris),
cylindrical UVs.
cartoon: another identity (seed 11) with cartoon proportions (big eyes, wide jaw, small chin),
skin and eyeballs (scaled by the warp with the sockets), remeshed to ~16k faces.
Needs ICT FaceKit (``toporig_cli.data.ict.find_ict``).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from toporig_cli.core.asset import Asset, Material, Primitive
from toporig_cli.data import identities as idn
from toporig_cli.data import variants as var
from toporig_cli.data.ict import load_ict
from toporig_cli.data.remesh import RemeshSpec, remesh
from toporig_cli.export.gltf import write_gltf

HERE = Path(__file__).resolve().parent
SKIN = np.array([0.86, 0.70, 0.60, 1.0])
SCLERA = np.array([0.93, 0.91, 0.88, 1.0])
IRIS = np.array([0.30, 0.20, 0.12, 1.0])
PUPIL = np.array([0.03, 0.03, 0.03, 1.0])


def _part(model, neutral: np.ndarray, groups: tuple[str, ...], target_vertices: int
          ) -> tuple[np.ndarray, np.ndarray]:
    v = var.make_variant(model, var.VariantSpec(groups=groups, neck_cut_y=-9.0))
    return remesh(neutral[v.vertex_ids], v.faces, RemeshSpec("isotropic", target_vertices))


def _eyeballs(model, neutral: np.ndarray, target_vertices: int
              ) -> tuple[np.ndarray, np.ndarray]:
    """One opaque ball per eye: ICT's outer (corneal) shell of each eye, remeshed finely enough
    that the iris and pupil have crisp edges. Colouring both of ICT's nested shells opaque, at
    a few hundred vertices each, gives a ragged, off-centre iris."""
    from toporig_cli.core.weld import face_components

    v = var.make_variant(model, var.VariantSpec(groups=("eyeballs",)))
    p = neutral[v.vertex_ids]
    lab = face_components(len(p), v.faces)[v.faces[:, 0]]
    keep = np.zeros(len(v.faces), bool)
    for side in (p[v.faces[:, 0], 0] < 0, p[v.faces[:, 0], 0] >= 0):
        size = {c: np.ptp(p[v.faces[lab == c].ravel()], axis=0).sum()
                for c in np.unique(lab[side])}
        keep |= lab == max(size, key=size.get)
    return remesh(p, v.faces[keep], RemeshSpec("isotropic", target_vertices))


def _eye_colors(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(N, 4) sclera/iris/pupil colours per eyeball component, by angle from its front."""
    from toporig_cli.core.weld import face_components

    lab = face_components(len(vertices), faces)
    col = np.tile(SCLERA, (len(vertices), 1))
    for c in np.unique(lab):
        ids = np.flatnonzero(lab == c)
        p = vertices[ids]
        center = 0.5 * (p.min(0) + p.max(0))
        d = p - center
        cos = d[:, 2] / np.maximum(np.linalg.norm(d, axis=1), 1e-12)
        col[ids[cos > np.cos(np.radians(33))]] = IRIS
        col[ids[cos > np.cos(np.radians(12))]] = PUPIL
    return col


def make_head(seed: int, cartoon: bool, with_eyes: bool, target_vertices: int
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    model = load_ict()
    rng = np.random.default_rng(seed)
    coeffs = rng.normal(0.0, 0.8, model.identity_modes.shape[0])
    neutral = model.neutral + np.tensordot(coeffs, model.identity_modes, axes=1)
    lm = neutral[model.landmarks68]
    if cartoon:
        eyes = lm[36:48].reshape(2, 6, 3).mean(axis=1) - np.array([0.0, 0.0, 0.8])
        y_mouth = float(lm[48:60, 1].mean())
        ops = [("bulge", {"center": e, "radius": 2.2, "amount": 0.45}) for e in eyes]
        ops += [("widen_below", {"y0": y_mouth + 2.0, "y1": y_mouth - 3.0, "center_x": 0.0,
                                 "factor": float(np.exp(0.2))}),
                ("bulge", {"center": lm[8] - np.array([0.0, 0.0, 1.0]), "radius": 2.5,
                           "amount": -0.3})]
        warp = idn.Warp(ops)
    else:
        warp = idn.random_warp(rng, model, neutral, strength=0.6)
    neutral = warp(neutral)
    skin_v, skin_f = _part(model, neutral, ("skin", "eye_sockets"), target_vertices)
    parts = [(skin_v, skin_f, np.tile(SKIN, (len(skin_v), 1)))]
    if with_eyes:
        ev, ef = _eyeballs(model, neutral, 3000)
        parts.append((ev, ef, _eye_colors(ev, ef)))
    verts, faces, cols, off = [], [], [], 0
    for v, f, c in parts:
        verts.append(v)
        faces.append(f + off)
        cols.append(c)
        off += len(v)
    return np.concatenate(verts), np.concatenate(faces), np.concatenate(cols)


def cylinder_uv(v: np.ndarray) -> np.ndarray:
    """(N, 2) UVs (glTF convention, v down): angle about the vertical axis, height."""
    u = np.arctan2(v[:, 0], v[:, 2]) / (2 * np.pi) + 0.5
    h = (v[:, 1] - v[:, 1].min()) / np.ptp(v[:, 1])
    return np.round(np.c_[u, 1.0 - h], 5)


def write_obj(path: Path, v: np.ndarray, f: np.ndarray, c: np.ndarray) -> None:
    uv = cylinder_uv(v)
    rows = [f"v {a:.5f} {b:.5f} {d:.5f} {r:.3f} {g:.3f} {bb:.3f}"
            for (a, b, d), (r, g, bb, _) in zip(v, c)]
    rows += [f"vt {a:.5f} {1.0 - b:.5f}" for a, b in uv]  # OBJ: v up
    rows += [f"f {a}/{a} {b}/{b} {d}/{d}" for a, b, d in f + 1]
    path.write_text("# toporig example head (make_example.py)\n" + "\n".join(rows) + "\n")


def write_ply(path: Path, v: np.ndarray, f: np.ndarray, c: np.ndarray) -> None:
    import trimesh

    uv = cylinder_uv(v)
    mesh = trimesh.Trimesh(v, f, vertex_colors=(np.clip(c, 0, 1) * 255).astype(np.uint8),
                           visual=None, process=False)
    mesh.visual.vertex_colors = (np.clip(c, 0, 1) * 255).astype(np.uint8)
    mesh.vertex_attributes["s"] = uv[:, 0]
    mesh.vertex_attributes["t"] = 1.0 - uv[:, 1]
    path.write_bytes(mesh.export(file_type="ply", encoding="binary"))


def write_glb(path: Path, v: np.ndarray, f: np.ndarray, c: np.ndarray) -> None:
    prim = Primitive(positions=v, triangles=f, colors=c, uv=cylinder_uv(v), material=0,
                     name=path.stem)
    asset = Asset(path=path.with_suffix(".src"), format="obj", primitives=[prim],
                  materials=[Material(name="head", base_color=(1.0, 1.0, 1.0, 1.0))])
    write_gltf(asset, [np.zeros((0, len(v), 3))], [], path, normals=False)


def main(out: Path = HERE) -> None:
    v, f, c = make_head(7, cartoon=False, with_eyes=True, target_vertices=10000)
    write_obj(out / "head.obj", v, f, c)
    write_ply(out / "head.ply", v, f, c)
    write_glb(out / "head.glb", v, f, c)
    print(f"head: {len(v)} vertices, {len(f)} faces")
    v, f, c = make_head(11, cartoon=True, with_eyes=True, target_vertices=8000)
    write_glb(out / "cartoon.glb", v, f, c)
    print(f"cartoon: {len(v)} vertices, {len(f)} faces")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else HERE)
