"""Inserted eyeballs and inner mouth sit behind the skin: the neutral render with them equals the
render without them outside the eye and mouth openings (real MediaPipe landmarks on real CPU
renders). Heads made from ICT: closed lids and lips (one surface), a sculpted eye (the eye a
dome of the face surface), empty sockets (eyeballs and sockets removed); and examples/head.glb
through the whole rig, at neutral and at jawOpen."""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
from _ict_rig import EYEBALL_NEG_X, EYEBALL_POS_X, ict_delta, ict_landmarks, ict_neutral, ict_welded

from toporig_cli.controls import GAZE
from toporig_cli.core.asset import Asset, Primitive
from toporig_cli.core.geometry import fit_sphere
from toporig_cli.core.weld import WeldedMesh, weld
from toporig_cli.errors import LandmarkError
from toporig_cli.landmarks.schema import LandmarkSet, evaluate_anchors
from toporig_cli.rig.cavity import EYE_LOOPS, INNER_LIP_LOOP, Skin, boundary_loops, mouth_hole
from toporig_cli.rig.eyeball import (IRIS_ANGLE_DEG, PUPIL_ANGLE_DEG, eye_holes, eyeball_mesh,
                                     socket_opening)
from toporig_cli.rig.eyes import find_eyes
from toporig_cli.rig.gaze import eye_gaze_targets
from toporig_cli.rig.mouth import JAW_CONTROLS
from toporig_cli.rig.preview import neutral_difference
from toporig_cli.rig.procedural_mouth import build_inner_mouth, head_axes, mouth_frame

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "head.glb"
SKIN_END, MOUTH_SOCKET_END, EYE_SOCKET_END = 11248, 13294, 14062  # ICT's part ranges
UP, FWD = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])


def _weld(v: np.ndarray, f: np.ndarray, name: str) -> WeldedMesh:
    return weld(Asset(path=Path(name), format="obj", primitives=[Primitive(positions=v,
                                                                           triangles=f)]))


def _small_loops(v: np.ndarray, f: np.ndarray) -> list[np.ndarray]:
    """The eye and mouth holes of ICT's skin (not the neck cut)."""
    return [ids for ids in boundary_loops(f) if np.ptp(v[ids, 0]) < 8.0]


def _capped(v: np.ndarray, f: np.ndarray, loops: list[np.ndarray]):
    """Close each hole with a fan from its centroid (the lids or lips become one surface)."""
    verts, faces, n = [v], [f], len(v)
    for ids in loops:
        verts.append(v[ids].mean(0)[None])
        faces.append(np.c_[ids, np.roll(ids, -1), np.full(len(ids), n)])
        n += 1
    return np.concatenate(verts), np.concatenate(faces)


@lru_cache(maxsize=4)
def _head(ict_dir: Path, kind: str) -> tuple[WeldedMesh, LandmarkSet]:
    """A test head from ICT and the real detector's landmarks on it.

    closed: skin with both blinks applied, eye and mouth holes capped. sculpted: skin whose eye
    holes are filled with domes following ICT's eyeball, mouth capped. sockets: skin and mouth
    socket, no eyeballs and no eye sockets (two open holes). cups: the same with ICT's eye
    sockets (closed cups behind the lids, no hole in the surface)."""
    from toporig_cli.landmarks.pipeline import detect_landmarks

    v, f = ict_neutral(ict_dir)
    if kind == "sockets":
        f = f[(f < MOUTH_SOCKET_END).all(1)]
    elif kind == "cups":
        f = f[(f < EYE_SOCKET_END).all(1)]
    else:
        f = f[(f < SKIN_END).all(1)]
        if kind == "closed":
            v = v + ict_delta(ict_dir, "eyeBlink_L") + ict_delta(ict_dir, "eyeBlink_R")
            v, f = _capped(v, f, _small_loops(v, f))
        else:
            v, f = _domes(v, f)
    mesh = _weld(v, f, f"{kind}.obj")
    return mesh, detect_landmarks(mesh.vertices, mesh.faces, up=UP, forward=FWD)


def _domes(v: np.ndarray, f: np.ndarray, rings: int = 6):
    loops = _small_loops(v, f)
    mouth = [ids for ids in loops if v[ids, 1].mean() < 0]
    v, f = _capped(v, f, mouth)
    verts, faces, n = [v], [f], len(v)
    for ball in (EYEBALL_POS_X, EYEBALL_NEG_X):
        c, _, _ = fit_sphere(v[ball])
        apex = v[ball][np.argmax(v[ball, 2])]
        ids = next(i for i in loops if np.linalg.norm(v[i].mean(0) - apex) < 2.0)
        rim = v[ids]
        ring_ids = [ids]
        r_rim, r_apex = np.linalg.norm(rim - c, axis=1), np.linalg.norm(apex - c)
        for k in range(1, rings):
            t = k / rings
            q = (1 - t) * rim + t * apex - c
            q = c + q / np.linalg.norm(q, axis=1, keepdims=True) * ((1 - t) * r_rim
                                                                   + t * r_apex)[:, None]
            verts.append(q)
            ring_ids.append(np.arange(n, n + len(ids)))
            n += len(ids)
        verts.append(apex[None])
        for a, b in zip(ring_ids[:-1], ring_ids[1:]):
            faces += [np.c_[a, np.roll(a, -1), b], np.c_[np.roll(a, -1), np.roll(b, -1), b]]
        last = ring_ids[-1]
        faces.append(np.c_[last, np.roll(last, -1), np.full(len(last), n)])
        n += 1
    return np.concatenate(verts), np.concatenate(faces)


def _cup_rims(mesh: WeldedMesh, lm: LandmarkSet, eyes) -> list[np.ndarray]:
    skin = Skin.of(mesh.vertices, mesh.faces, lm.up, lm.forward)
    width = 2.6  # ICT's eye-corner distance, about
    return [socket_opening(skin, e.center + 1.0 * e.radius * lm.forward, width, lm.up,
                           lm.forward) for e in eyes]


def _hole_rims(mesh: WeldedMesh, lm: LandmarkSet) -> list[np.ndarray]:
    left, up, fwd = head_axes(lm.up, lm.forward)
    return [loop for _, loop, _ in eye_holes(mesh, left, up, fwd, lm.points[lm.valid])]


@pytest.mark.parametrize("kind", ["closed", "sculpted"])
def test_fused_heads_look_the_same_with_the_inserted_parts(ict_dir: Path, kind: str):
    """Closed lids and lips, or a sculpted eye: the eyeballs and the whole inner mouth are
    inserted behind the surface and no pixel of the neutral changes (measured: 0 of 0 differ
    on both heads, 512 px renders)."""
    mesh, lm = _head(ict_dir, kind)
    eyes = find_eyes(mesh, lm)
    assert [e.fused for e in eyes] == [True, True]
    mouth = build_inner_mouth(lm, skin=mesh)
    assert {p.role for p in mouth} >= {"teeth_upper", "teeth_lower", "tongue"}
    extras = [x for e in eyes for x in e.extras] + mouth
    diff = neutral_difference(mesh.vertices, mesh.faces, extras, lm)
    print(kind, {k: v for k, v in diff.items() if k != "mask"})
    assert diff["outside"] == 0
    assert diff["differ"] == 0  # sealed: nothing shows even inside the openings
    for yaw in (-20.0, 20.0):  # a 3/4 view in a viewer
        assert neutral_difference(mesh.vertices, mesh.faces, extras, lm, size=256,
                                  yaw_deg=yaw)["outside"] == 0


def test_without_the_fit_the_parts_would_show(ict_dir: Path):
    """The nominal eyeball on the closed lids stands out of them: the fit is what hides it."""
    mesh, lm = _head(ict_dir, "closed")
    eyes = find_eyes(mesh, lm)
    left, up, fwd = head_axes(lm.up, lm.forward)
    nominal = []
    for k, eye in enumerate(eyes):
        lids = lm.points[list(EYE_LOOPS[k])].mean(0)
        r = 0.45 * np.linalg.norm(lm.points[33] - lm.points[133])
        nominal.append(eyeball_mesh(lids + 0.1 * r * fwd - r * fwd, r, fwd, up))
    diff = neutral_difference(mesh.vertices, mesh.faces, nominal, lm)
    assert diff["outside"] > 20


@pytest.mark.parametrize("kind", ["sockets", "cups"])
def test_empty_sockets_get_eyeballs(ict_dir: Path, kind: str):
    """No eyeballs: the detector's eye landmarks fall into the sockets, which are found from
    the skin's boundary loops (holes) or its depth (cups), and an eyeball is fitted behind each
    opening; all 8 gaze targets turn them. The balls show only through the openings."""
    mesh, lm = _head(ict_dir, kind)
    eyes = find_eyes(mesh, lm)
    assert [e.side for e in eyes] == ["left", "right"] and all(e.fused for e in eyes)
    for eye in eyes:
        assert 1.2 < eye.radius < 1.8  # ICT's own: 1.575 cm
        assert abs(eye.center[0]) > 2.0 and (eye.center[0] > 0) == (eye.side == "left")
    moved = set()
    for eye in eyes:
        _, extra = eye_gaze_targets(eye, mesh.vertices, lm.up, lm.forward)
        for name, d in extra[0].items():
            if np.abs(d).max() > 0.1 * eye.radius:
                moved.add(name)
    assert moved == set(GAZE)
    diff = neutral_difference(mesh.vertices, mesh.faces, [x for e in eyes for x in e.extras], lm,
                              extra_loops=_hole_rims(mesh, lm) + _cup_rims(mesh, lm, eyes))
    print(kind, {k: v for k, v in diff.items() if k != "mask"})
    assert diff["outside"] == 0 and diff["differ"] > 1000  # the balls fill the openings


def test_empty_sockets_without_any_eye_landmark(ict_dir: Path):
    """Every eye landmark missing (today: "no eyes: gaze: no eye landmarks"): the holes alone
    place both eyeballs."""
    mesh, lm = _head(ict_dir, "sockets")
    pts = lm.points.copy()
    pts[[i for loop in EYE_LOOPS for i in loop] + list(range(468, 478))] = np.nan
    eyes = find_eyes(mesh, replace(lm, points=pts))
    assert sorted(e.side for e in eyes) == ["left", "right"]
    assert all(1.2 < e.radius < 1.8 for e in eyes)


def test_nothing_inserted_where_nothing_fits(ict_dir: Path):
    """Holes too big to be an eye or a mouth opening (faces cut away around the eyes and the
    mouth): any eyeball or mouth would show through them, so none is inserted, and the
    errors say so (the rig logs them and its summary says no mouth / no eyes)."""
    v, f = ict_neutral(ict_dir)
    base = ict_landmarks(ict_dir, ict_welded(ict_dir))
    f = f[(f < MOUTH_SOCKET_END).all(1)]
    centroid = v[f].mean(1)
    cut = np.zeros(len(f), bool)
    for p, radius in zip(base.points[[468, 473, 13]], (3.5, 3.5, 4.5)):
        cut |= np.linalg.norm(centroid - p, axis=1) < radius
    mesh = _weld(v, f[~cut], "cut.obj")
    pts = base.points.copy()
    pts[[468, 473]] = np.nan  # no eyeballs: the irises are gone
    lm = replace(base, points=pts, face=np.full(478, -1))
    with pytest.raises(LandmarkError, match="no eyeball fits"):
        find_eyes(mesh, lm)
    with pytest.raises(LandmarkError, match="not inserted"):
        build_inner_mouth(lm, skin=mesh)


def test_inserted_eyeball_has_iris_and_pupil_texture():
    from toporig_cli.landmarks.pipeline import decode_image
    from toporig_cli.landmarks.render import sample_texture

    ball = eyeball_mesh(np.zeros(3), 1.2, FWD, UP, iris_color=(0.1, 0.3, 0.6, 1.0))
    assert ball.colors is None and ball.material.base_color == (1.0, 1.0, 1.0, 1.0)
    image = decode_image(ball.texture)
    polar = np.degrees(np.arccos(np.clip((ball.positions @ FWD) / 1.2, -1, 1)))
    rgb = sample_texture(image, np.c_[ball.uv[:, 0], 1.0 - ball.uv[:, 1]])
    pupil, iris = polar < 0.7 * PUPIL_ANGLE_DEG, (polar > 1.3 * PUPIL_ANGLE_DEG) & (
        polar < 0.8 * IRIS_ANGLE_DEG)
    sclera = polar > 1.3 * IRIS_ANGLE_DEG
    assert pupil.any() and iris.any() and sclera.any()
    assert rgb[pupil].max() < 0.1
    assert (rgb[iris][:, 2] > rgb[iris][:, 0]).all()  # the blue iris asked for
    assert rgb[sclera].min() > 0.8
    # the texture's top half is the eye's up: the uv map is not mirrored
    top = ball.positions @ UP > 0.5
    assert (ball.uv[top, 1] < 0.5).all()


def test_example_head_rig_shows_the_mouth_only_between_the_lips():
    """examples/head.glb through the whole rig (bundled weights, real detection): neutral with
    and without the inserted parts differ only inside the openings (before the fit: 105 px
    outside, the bag's edge at both mouth corners and under the lower lip); at jawOpen, jawLeft,
    jawRight and jawForward the teeth stay behind the lips and chin (differences only inside
    the moved lip loop or the mouth hole's rim)."""
    from toporig_cli.io import load_asset
    from toporig_cli.rig.pipeline import RigOptions, rig_asset

    asset = load_asset(EXAMPLE)
    res = rig_asset(asset, None, RigOptions(controls=JAW_CONTROLS + ("mouthSmile_L",)))
    mesh, lm = res.welded, res.landmarks
    assert res.info["mouth"] == "inserted"
    fr = mouth_frame(lm)
    rim = mouth_hole(mesh.vertices, mesh.faces, mesh.components, fr.origin, fr.width, fr.left)
    assert len(rim) > 10
    diff = neutral_difference(mesh.vertices, mesh.faces, res.extras, lm)
    print("head.glb neutral", {k: v for k, v in diff.items() if k != "mask"})
    assert diff["outside"] == 0 and diff["differ"] > 0  # teeth show between the parted lips
    for name in JAW_CONTROLS:
        j = res.names.index(name)
        moved = mesh.vertices + res.deltas[j]
        pts = evaluate_anchors(moved, mesh.faces, lm.face, lm.bary)
        pose_lm = replace(lm, points=np.where(lm.valid[:, None], pts, np.nan))
        parts = [replace(x, positions=x.positions + x.deltas[j]) for x in res.extras]
        # the carried lip loop lags the opened corners: the hole's own rim bounds it too
        diff = neutral_difference(moved, mesh.faces, parts, pose_lm, extra_loops=[moved[rim]])
        print("head.glb", name, {k: v for k, v in diff.items() if k != "mask"},
              "lip loop found", np.isfinite(pts[list(INNER_LIP_LOOP)]).all())
        assert diff["outside"] == 0


def test_inserted_eyeballs_export_with_their_iris_texture(ict_dir: Path, tmp_path: Path):
    """Written to GLB (official validator when installed, read back by pygltflib and trimesh):
    each inserted eyeball is a primitive with TEXCOORD_0 and a material whose base-colour
    texture is the iris PNG, so viewers that ignore vertex colours show the iris too."""
    import trimesh
    from readback import accessor, load

    from toporig_cli.export.gltf import write_gltf
    from toporig_cli.landmarks.pipeline import decode_image

    mesh, lm = _head(ict_dir, "sockets")
    eyes = find_eyes(mesh, lm)
    balls = [x for e in eyes for x in e.extras]
    for x in balls:
        x.deltas = np.zeros((1, len(x.positions), 3), np.float32)
    asset = Asset(path=tmp_path / "sockets.obj", format="obj",
                  primitives=[Primitive(positions=mesh.vertices, triangles=mesh.faces)])
    out = tmp_path / "eyes.glb"
    write_gltf(asset, [np.zeros((1, len(mesh.vertices), 3))], ["eyeLookUp_L"], out,
               extra_primitives=balls)
    g = load(out)
    found = 0
    for m in g.meshes:
        for p in m.primitives:
            if p.material is None or not g.materials[p.material].name.startswith("eyeball"):
                continue
            mat = g.materials[p.material]
            found += 1
            uv = accessor(g, p.attributes.TEXCOORD_0)
            assert uv.shape == (len(balls[0].positions), 2) and (uv >= 0).all() and (uv <= 1).all()
            tex = mat.pbrMetallicRoughness.baseColorTexture
            assert tex is not None
            image = g.images[g.textures[tex.index].source]
            view = g.bufferViews[image.bufferView]
            png = g.binary_blob()[view.byteOffset or 0:(view.byteOffset or 0) + view.byteLength]
            assert decode_image(png).shape == (256, 256, 3)
    assert found == 2
    assert len(trimesh.load(out, force="scene").geometry) >= 3
    try:
        from toporig_cli.export.validate import ValidatorMissing, count_errors, validate_gltf

        assert count_errors(validate_gltf(out)) == 0
    except ValidatorMissing:
        pass


def test_partial_eye_gets_a_hidden_sclera_backing(ict_dir: Path):
    """ICT with the back halves of its eyeballs cut away: the front is found as the eye, a
    plain sclera backs it, fitted behind the front so that nothing changes at neutral."""
    v, f = ict_neutral(ict_dir)
    back = np.zeros(len(v), bool)
    for ball in (EYEBALL_POS_X, EYEBALL_NEG_X):
        c, _, _ = fit_sphere(v[ball])
        back[ball[v[ball, 2] < c[2]]] = True
    mesh = _weld(v, f[~back[f].any(1)], "front_eyes.obj")
    base = ict_landmarks(ict_dir, ict_welded(ict_dir))
    lm = replace(base, face=np.full(478, -1))
    eyes = find_eyes(mesh, lm)
    assert [e.fused for e in eyes] == [False, False]
    backings = [x for e in eyes for x in e.extras]
    assert [x.role for x in backings] == ["sclera_backing", "sclera_backing"]
    for e, x in zip(eyes, backings):
        assert np.linalg.norm(x.positions - e.center, axis=1).max() < e.radius
    diff = neutral_difference(mesh.vertices, mesh.faces, backings, lm)
    assert diff["differ"] == 0
