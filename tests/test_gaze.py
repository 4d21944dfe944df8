"""rig/eyes.py and rig/gaze.py: sphere fit, the App. C rotation, eye finding on ICT, inserted eyeballs;
rig/lid_follow.py: ICT's eyeLook lids scaled to the applied angle, kept out of the eye."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from _ict_rig import (EYEBALL_NEG_X, EYEBALL_POS_X, ict_delta, ict_detected_landmarks,
                      ict_landmark68, ict_landmarks, ict_neutral, ict_welded, random_rotation)

from toporig_cli.controls import GAZE
from toporig_cli.core.asset import Asset, Primitive
from toporig_cli.core.geometry import fit_sphere
from toporig_cli.core.weld import weld
from toporig_cli.landmarks.schema import LandmarkSet
from toporig_cli.rig.eyes import find_eyes
from toporig_cli.rig.gaze import (DEFAULT_GAZE_MAX_DEG, eye_gaze_targets, gaze_targets,
                                  parse_gaze_max_deg)
from toporig_cli.rig.lid_follow import ICT_EYELOOK_DEG, lid_follow_targets, lid_penetration
from toporig_cli.rig.shapes import uv_sphere
from toporig_cli.rig.spheres import gaze_rotation, rotation_between

UP = np.array([0.0, 1.0, 0.0])
FWD = np.array([0.0, 0.0, 1.0])


def _assert_rigid(points: np.ndarray, deltas: np.ndarray, center: np.ndarray, radius: float):
    moved = points + deltas
    d0 = np.linalg.norm(points - center, axis=1)
    d1 = np.linalg.norm(moved - center, axis=1)
    assert np.abs(d1 - d0).max() <= 1e-4 * radius
    idx = np.random.default_rng(0).choice(len(points), size=(500, 2))
    p0 = np.linalg.norm(points[idx[:, 0]] - points[idx[:, 1]], axis=1)
    p1 = np.linalg.norm(moved[idx[:, 0]] - moved[idx[:, 1]], axis=1)
    assert np.abs(p1 - p0).max() <= 1e-4 * radius


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    cos = a @ b / np.linalg.norm(a) / np.linalg.norm(b)
    return float(np.degrees(np.arccos(np.clip(cos, -1, 1))))


def test_fit_sphere_recovers_center_and_radius():
    rng = np.random.default_rng(1)
    unit, _ = uv_sphere(20, 30)
    pts = np.array([1.0, -2.0, 3.0]) + 1.3 * unit + rng.normal(scale=1e-3, size=unit.shape)
    bulge = unit[:, 2] > 0.9  # a cornea-like bulge the trimmed fit ignores
    pts[bulge] += 0.15 * unit[bulge]
    c, r, rms = fit_sphere(pts)
    assert np.allclose(c, [1, -2, 3], atol=5e-3) and abs(r - 1.3) < 5e-3 and rms < 3e-3


def test_rotation_between_is_proper_and_maps_u_to_v():
    rng = np.random.default_rng(2)
    for _ in range(20):
        u, v = rng.normal(size=(2, 3))
        u, v = u / np.linalg.norm(u), v / np.linalg.norm(v)
        r = rotation_between(u, v)
        assert np.allclose(r @ r.T, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(r), 1)
        assert np.allclose(r @ u, v, atol=1e-12)
    assert np.array_equal(rotation_between(FWD, FWD), np.eye(3))
    r = rotation_between(FWD, -FWD)
    assert np.allclose(r @ FWD, -FWD) and np.isclose(np.linalg.det(r), 1)


def test_gaze_rotation_clips_at_max_angle():
    r = 1.2
    for s, expect in ((0.1, np.degrees(np.arcsin(0.1 / r))), (5.0, 30.0), (-5.0, -30.0)):
        rot, theta = gaze_rotation(FWD, UP, r, 30.0, displacement=s)
        assert np.isclose(np.degrees(theta), expect)
        assert np.isclose(_angle(FWD, rot @ FWD), abs(expect))
    rot, theta = gaze_rotation(FWD, UP, r, 30.0, displacement=0.0)
    assert theta == 0.0 and np.array_equal(rot, np.eye(3))
    rot, theta = gaze_rotation(FWD, FWD, r, 30.0)  # no tangent component: identity
    assert np.array_equal(rot, np.eye(3))


@pytest.mark.parametrize("side,x", [("left", 3.0), ("right", -3.0)])
def test_gaze_targets_synthetic_eye(side, x):
    unit, _ = uv_sphere(16, 24)
    c, r = np.array([x, 3.6, 8.0]), 1.5
    pts = c + r * unit
    p = c + r * FWD
    limits = {"up": 20.0, "down": 28.0, "in": 31.0, "out": 36.0}
    targets = gaze_targets(pts, c, r, p, UP, FWD, limits, side=side)
    suffix = "_L" if side == "left" else "_R"
    assert sorted(targets) == sorted(n for n in GAZE if n.endswith(suffix))
    front = np.argmax(unit[:, 2])  # the vertex at the iris
    for name, delta in targets.items():
        assert delta.shape == pts.shape
        _assert_rigid(pts, delta, c, r)
        word = name[len("eyeLook"):-2].lower()
        moved = pts[front] + delta[front]
        assert np.isclose(_angle(pts[front] - c, moved - c), limits[word], atol=1e-6)
    up_move = targets["eyeLookUp" + suffix][front]
    assert up_move[1] > 0 and abs(up_move[0]) < 1e-9
    assert targets["eyeLookDown" + suffix][front][1] < 0
    # In: toward the midline x = 0; Out: away from it
    assert np.sign(targets["eyeLookIn" + suffix][front][0]) == -np.sign(x)
    assert np.sign(targets["eyeLookOut" + suffix][front][0]) == np.sign(x)


def test_parse_gaze_max_deg():
    assert parse_gaze_max_deg(None) == DEFAULT_GAZE_MAX_DEG
    assert parse_gaze_max_deg("20") == {"up": 20, "down": 20, "in": 20, "out": 20}
    got = parse_gaze_max_deg("up=10, out=40")
    assert got["up"] == 10 and got["out"] == 40 and got["down"] == DEFAULT_GAZE_MAX_DEG["down"]
    for bad in ("sideways=3", "up=abc", "95"):
        with pytest.raises(ValueError):
            parse_gaze_max_deg(bad)


def test_find_eyes_on_ict(ict_dir: Path):
    mesh = ict_welded(ict_dir)
    lm = ict_landmarks(ict_dir, mesh)
    eyes = find_eyes(mesh, lm)
    assert [e.side for e in eyes] == ["left", "right"]
    wm = mesh.corner_maps[0]
    for eye, ict_ids in zip(eyes, (EYEBALL_POS_X, EYEBALL_NEG_X)):
        assert not eye.fused and eye.extras == []
        # exactly ICT's eyeball layers (sclera + inner sphere), no lashes/occlusion/tear line
        assert set(eye.vertices.tolist()) == set(wm[ict_ids].tolist())
        assert 1.4 < eye.radius < 1.7
        assert eye.fit_rms < 0.05 * eye.radius  # measured 0.050 cm on r = 1.575 cm
        assert (eye.center[0] > 0) == (eye.side == "left")
    left, right = eyes
    targets, _ = eye_gaze_targets(left, mesh.vertices, lm.up, lm.forward)
    pts = mesh.vertices[left.vertices]
    for name, delta in targets.items():
        _assert_rigid(pts, delta, left.center, left.radius)
    iris = np.argmin(np.linalg.norm(pts - left.iris_center, axis=1))
    assert targets["eyeLookUp_L"][iris] @ lm.up > 0
    assert targets["eyeLookIn_L"][iris][0] < 0  # left eye looks in toward -X (the nose)
    # the right eye's vertices are not in the left eye's targets
    assert not set(left.vertices.tolist()) & set(right.vertices.tolist())


def test_find_eyes_with_detected_landmarks(ict_dir: Path):
    """MediaPipe's iris 468 is the subject's right eye (ICT: -X), 473 the left (+X); the eyes
    are found from the real detector's points too."""
    mesh = ict_welded(ict_dir)
    lm = ict_detected_landmarks(ict_dir)
    assert lm.points[468, 0] < 0 < lm.points[473, 0]
    assert lm.points[33, 0] < 0 < lm.points[263, 0]
    eyes = find_eyes(mesh, lm)
    wm = mesh.corner_maps[0]
    assert [e.side for e in eyes] == ["left", "right"]
    for eye, ict_ids in zip(eyes, (EYEBALL_POS_X, EYEBALL_NEG_X)):
        assert set(eye.vertices.tolist()) == set(wm[ict_ids].tolist())


def test_find_eyes_seen_narrower_than_they_are(ict_dir: Path):
    """On huge caricature eyes the detector puts the eye corners 20-25% too close together;
    each eye's landmarks drawn 35% toward its iris, ICT's eyeball layers are still found, not
    an eyeball inserted over them (with an eyeball's bounding box capped at 2.5 eye widths,
    as it was, they were not)."""
    from dataclasses import replace

    mesh = ict_welded(ict_dir)
    lm = ict_landmarks(ict_dir, mesh)
    pts = lm.points.copy()
    for iris in (468, 473):
        near = np.linalg.norm(pts - pts[iris], axis=1) < 2.0
        pts[near] = pts[iris] + 0.65 * (pts[near] - pts[iris])
    eyes = find_eyes(mesh, replace(lm, points=pts))
    wm = mesh.corner_maps[0]
    for eye, ict_ids in zip(eyes, (EYEBALL_POS_X, EYEBALL_NEG_X)):
        assert not eye.fused
        assert set(eye.vertices.tolist()) == set(wm[ict_ids].tolist())


def test_find_eyes_on_rotated_ict(ict_dir: Path):
    v, f = ict_neutral(ict_dir)
    rot = random_rotation(7)
    shift = np.array([3.0, -40.0, 12.0])
    asset = Asset(path=Path("r.obj"), format="obj",
                  primitives=[Primitive(positions=v @ rot.T + shift, triangles=f)])
    mesh = weld(asset)
    base = ict_landmarks(ict_dir, ict_welded(ict_dir))
    lm = LandmarkSet(points=base.points @ rot.T + shift, face=base.face, bary=base.bary,
                     confidence=base.confidence, up=rot @ base.up, forward=rot @ base.forward,
                     head_height=base.head_height)
    eyes = find_eyes(mesh, lm)
    assert [e.side for e in eyes] == ["left", "right"]
    assert set(eyes[0].vertices.tolist()) == set(mesh.corner_maps[0][EYEBALL_POS_X].tolist())
    targets, _ = eye_gaze_targets(eyes[0], mesh.vertices, lm.up, lm.forward)
    pts = mesh.vertices[eyes[0].vertices]
    iris = np.argmin(np.linalg.norm(pts - eyes[0].iris_center, axis=1))
    assert targets["eyeLookUp_L"][iris] @ lm.up > 0
    for delta in targets.values():
        _assert_rigid(pts, delta, eyes[0].center, eyes[0].radius)


def test_missing_eyes_get_inserted_eyeballs(ict_dir: Path):
    v, f = ict_neutral(ict_dir)
    eyeball = np.zeros(len(v), bool)
    eyeball[EYEBALL_POS_X] = eyeball[EYEBALL_NEG_X] = True
    keep = ~eyeball[f].any(1)
    asset = Asset(path=Path("noeyes.obj"), format="obj",
                  primitives=[Primitive(positions=v, triangles=f[keep])])
    mesh = weld(asset)
    lm = ict_landmarks(ict_dir, ict_welded(ict_dir))
    lm.face[:] = -1  # the anchors refer to the other mesh; find_eyes only needs the points
    eyes = find_eyes(mesh, lm)
    assert [e.side for e in eyes] == ["left", "right"]
    for eye in eyes:
        assert eye.fused and len(eye.vertices) == 0 and len(eye.extras) == 1
        ball = eye.extras[0]
        assert ball.role == "eyeball" and ball.name == "eyeball" + eye.suffix
        assert ball.uv.shape == (len(ball.positions), 2) and ball.texture[:4] == b"\x89PNG"
        # behind the eye opening: the centre is r behind the iris point along -forward
        assert (eye.iris_center - eye.center) @ lm.forward > 0.9 * eye.radius
        assert 0.9 < eye.radius < 1.6
        targets = gaze_targets(ball.positions, eye.center, eye.radius, eye.iris_center,
                               lm.up, lm.forward, side=eye.side)
        for delta in targets.values():
            _assert_rigid(ball.positions, delta, eye.center, eye.radius)


def test_source_iris_colors_from_vertex_colors():
    faces = np.array([[0, 1, 2], [2, 3, 0]])
    vc = np.array([[1.0, 0, 0, 1], [1.0, 0, 0, 1], [1.0, 0, 0, 1], [0, 0, 1.0, 1]])
    lm = LandmarkSet(points=np.full((478, 3), np.nan), face=np.full(478, -1),
                     bary=np.zeros((478, 3)), confidence=np.zeros(478), up=UP, forward=FWD,
                     head_height=1.0)
    lm.face[[468, 469]] = 0
    lm.bary[[468, 469]] = [1 / 3, 1 / 3, 1 / 3]
    from toporig_cli.rig.eyes import source_iris_colors
    got = source_iris_colors({"vertex_colors": vc}, faces, lm)
    assert list(got) == [0] and np.allclose(got[0], (1, 0, 0, 1))


# ---------------------------------------------------------------------------------------------
# Lid follow (rig/lid_follow.py) with ICT's own eyeLook deltas.

def _welded_delta(ict_dir: Path, mesh, name: str) -> np.ndarray:
    d = np.zeros_like(mesh.vertices)
    d[mesh.corner_maps[0]] = ict_delta(ict_dir, name)
    return d


def test_ict_eyelook_angle_is_the_upper_lid_turn_in_eyelookdown(ict_dir: Path):
    v, _ = ict_neutral(ict_dir)
    lm68 = ict_landmark68(ict_dir)
    for side, ball, lid in (("L", EYEBALL_POS_X[:770], (43, 44)), ("R", EYEBALL_NEG_X[:770], (37, 38))):
        c, _, _ = fit_sphere(v[ball])
        ids = lm68[list(lid)]
        x0 = v[ids].mean(0) - c
        x1 = (v[ids] + ict_delta(ict_dir, f"eyeLookDown_{side}")[ids]).mean(0) - c
        turn = np.degrees(np.arctan2(x0[1], x0[2]) - np.arctan2(x1[1], x1[2]))
        assert abs(turn - ICT_EYELOOK_DEG) < 0.5, turn  # measured 24.8 deg


def _check_lid_follow(ict_dir: Path, mesh, eyes, limits: dict[str, float]) -> dict:
    skin = {n: _welded_delta(ict_dir, mesh, n) for n in GAZE}
    out = lid_follow_targets(skin, eyes, mesh.vertices, UP, FWD, limits)
    assert sorted(out) == sorted(GAZE)
    eye_ids = np.concatenate([e.vertices for e in eyes])
    report = {}
    for name, d in out.items():
        assert d.shape == mesh.vertices.shape and d.dtype == np.float32
        assert not d[eye_ids].any()  # eyeballs stay rigid: only the rotation moves them
        eye = next(e for e in eyes if e.suffix == name[-2:])
        raw = skin[name] * (limits[name[len("eyeLook"):-2].lower()] / ICT_EYELOOK_DEG)
        raw[eye_ids] = 0
        before = lid_penetration(raw, eye, mesh.vertices, UP, FWD, limits, name)
        after = lid_penetration(d, eye, mesh.vertices, UP, FWD, limits, name)
        assert after < 1e-6, (name, after)
        moving = np.linalg.norm(raw, axis=1) > 0.05
        same = np.linalg.norm(d - raw, axis=1) < 1e-6
        report[name] = (before, after, float(same[moving].mean()))
    return report


def test_lid_follow_on_ict_eyes(ict_dir: Path):
    """ICT's eyeballs: the lids move by ICT's deltas times applied / ICT angle (1.2x for a
    30 deg look down), never into the turned eye. Scaled alone, the turned cornea would cut
    0.08-0.10 radii (1.2-1.6 mm) into the lids and occlusion layer; pushed out, 0; about 90%
    of the moving vertices keep the scaled ICT motion exactly."""
    mesh = ict_welded(ict_dir)
    eyes = find_eyes(mesh, ict_landmarks(ict_dir, mesh))
    report = _check_lid_follow(ict_dir, mesh, eyes, DEFAULT_GAZE_MAX_DEG)
    print({k: tuple(round(x, 4) for x in v) for k, v in report.items()})
    assert min(v[2] for v in report.values()) > 0.85
    assert min(v[0] for v in report.values()) > 0.02  # there was something to push
    d = lid_follow_targets({"eyeLookDown_L": _welded_delta(ict_dir, mesh, "eyeLookDown_L")},
                           eyes, mesh.vertices, UP, FWD, {"down": 12.5})["eyeLookDown_L"]
    ref = _welded_delta(ict_dir, mesh, "eyeLookDown_L")
    lid = np.argmax(np.linalg.norm(ref, axis=1))
    np.testing.assert_allclose(d[lid], 0.5 * ref[lid], rtol=1e-5)  # half the angle, half the lid


def test_lid_follow_with_inserted_eyeballs(ict_dir: Path):
    """ICT without its eyeballs: inserted balls, ICT's lid deltas; at a wide 40 deg look the
    scaled lids would cut into the turned ball and are pushed out of it."""
    v, f = ict_neutral(ict_dir)
    eyeball = np.zeros(len(v), bool)
    eyeball[EYEBALL_POS_X] = eyeball[EYEBALL_NEG_X] = True
    mesh = weld(Asset(path=Path("noeyes.obj"), format="obj",
                      primitives=[Primitive(positions=v, triangles=f[~eyeball[f].any(1)])]))
    lm = ict_landmarks(ict_dir, ict_welded(ict_dir))
    lm.face[:] = -1
    eyes = find_eyes(mesh, lm)
    assert all(e.fused and e.extras for e in eyes)
    report = _check_lid_follow(ict_dir, mesh, eyes, {k: 40.0 for k in DEFAULT_GAZE_MAX_DEG})
    print({k: tuple(round(x, 4) for x in v) for k, v in report.items()})
    assert max(v[0] for v in report.values()) > 0  # the push had work to do
