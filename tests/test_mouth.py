"""rig/mouth.py and rig/procedural_mouth.py: Kabsch, rigid teeth, ICT coupling, inserted mouth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from _ict_rig import (LOWER_TEETH, UPPER_TEETH, ict_delta, ict_detected_landmarks,
                      ict_landmarks, ict_neutral, ict_welded, random_rotation)

from toporig_cli.core.asset import Asset, Primitive
from toporig_cli.core.weld import weld
from toporig_cli.errors import LandmarkError
from toporig_cli.landmarks.schema import LandmarkSet
from toporig_cli.rig.mouth import (find_oral_geometry, jaw_landmark_points, jaw_transforms,
                                   lower_jaw_rigid_motion, rigid_deltas, teeth_targets,
                                   tongue_out_target)
from toporig_cli.rig.procedural_mouth import build_inner_mouth, head_axes, mouth_frame

ICT_LOWER_TEETH_MOTION_CM = 4.128  # max |jawOpen delta| of ICT's lower teeth
COUPLING_MAX_BOUND_MM = 8.0  # measured 5.9 mm (14% of 41.3 mm)
COUPLING_MEAN_BOUND_MM = 4.0  # measured 3.0 mm (7%)


def _pairwise_preserved(points: np.ndarray, deltas: np.ndarray, tol: float) -> None:
    idx = np.random.default_rng(0).choice(len(points), size=(1000, 2))
    p0 = np.linalg.norm(points[idx[:, 0]] - points[idx[:, 1]], axis=1)
    moved = points + deltas
    p1 = np.linalg.norm(moved[idx[:, 0]] - moved[idx[:, 1]], axis=1)
    assert np.abs(p1 - p0).max() <= tol


def test_kabsch_recovers_rigid_motion_batched():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(9, 3))
    rots = np.stack([random_rotation(s) for s in range(4)])
    ts = rng.normal(size=(4, 3))
    y = np.einsum("kij,nj->kni", rots, x) + ts[:, None]
    r, t = jaw_transforms(x, y)
    assert np.allclose(r, rots, atol=1e-10) and np.allclose(t, ts, atol=1e-10)
    r1, t1 = lower_jaw_rigid_motion(x, y[2])
    assert np.allclose(r1, rots[2]) and np.allclose(t1, ts[2])
    # a mirrored target still gives a proper rotation
    r2, _ = lower_jaw_rigid_motion(x, x * np.array([-1.0, 1, 1]))
    assert np.isclose(np.linalg.det(r2), 1.0)
    with pytest.raises(LandmarkError):
        lower_jaw_rigid_motion(x[:2], y[0, :2])


def test_teeth_targets_are_rigid_and_upper_fixed():
    rng = np.random.default_rng(4)
    upper, lower, tongue = rng.normal(size=(3, 200, 3))
    x = rng.normal(size=(9, 3))
    # non-rigid "predicted" landmark motion: a rotation plus noise
    moved = np.stack([x @ random_rotation(s).T + 0.3 + rng.normal(scale=0.05, size=x.shape)
                      for s in range(5)])
    tt = teeth_targets(upper, lower, tongue, x, moved)
    assert tt.upper.shape == (5, 200, 3) and not tt.upper.any()
    for k in range(5):
        _pairwise_preserved(lower, tt.lower[k], 1e-9)
        _pairwise_preserved(tongue, tt.tongue[k], 1e-9)
    # with upper-face landmarks, the upper teeth follow the head rigidly
    tt2 = teeth_targets(upper, lower, tongue, x, moved, x, moved)
    assert tt2.upper.any()
    _pairwise_preserved(upper, tt2.upper[1], 1e-9)


def test_find_oral_geometry_on_ict(ict_dir: Path):
    mesh = ict_welded(ict_dir)
    lm = ict_landmarks(ict_dir, mesh)
    oral = find_oral_geometry(mesh, lm)
    wm = mesh.corner_maps[0]
    assert set(oral.upper_teeth.tolist()) == set(wm[UPPER_TEETH].tolist())
    assert set(oral.lower_teeth.tolist()) == set(wm[LOWER_TEETH].tolist())
    # ICT's gums+tongue+palate piece spans both jaws and is blended by height; the mouth
    # socket is part of the face surface and is not oral geometry of its own
    assert len(oral.bag) + len(oral.mixed) == 17039 - 14062
    assert oral.jaw_weight.shape == oral.vertices.shape
    w = dict(zip(oral.vertices.tolist(), oral.jaw_weight.tolist()))
    assert all(w[i] == 0 for i in oral.upper_teeth) and all(w[i] == 1 for i in oral.lower_teeth)


def test_jaw_coupling_matches_ict_lower_teeth(ict_dir: Path):
    """App. C check: Kabsch from the skin's jawOpen at the lower-jaw landmarks, applied to ICT's
    own lower teeth, against ICT's lower-teeth jawOpen."""
    mesh = ict_welded(ict_dir)
    lm = ict_landmarks(ict_dir, mesh)
    wm = mesh.corner_maps[0]
    delta = np.zeros_like(mesh.vertices)
    delta[wm] = ict_delta(ict_dir, "jawOpen")
    neutral = jaw_landmark_points(mesh.vertices, mesh.faces, lm)
    moved = jaw_landmark_points(mesh.vertices, mesh.faces, lm, delta[None])
    oral = find_oral_geometry(mesh, lm)
    tt = teeth_targets(mesh.vertices[oral.upper_teeth], mesh.vertices[oral.lower_teeth],
                       mesh.vertices[oral.tongue], neutral, moved)
    truth = delta[oral.lower_teeth]
    err_mm = np.linalg.norm(tt.lower[0] - truth, axis=1) * 10
    motion = np.linalg.norm(truth, axis=1).max()
    assert abs(motion - ICT_LOWER_TEETH_MOTION_CM) < 0.01
    print(f"\nICT jawOpen lower-teeth coupling residual: max {err_mm.max():.2f} mm, "
          f"mean {err_mm.mean():.2f} mm of {motion * 10:.1f} mm motion "
          f"({err_mm.max() / (motion * 10):.1%} / {err_mm.mean() / (motion * 10):.1%})")
    assert err_mm.max() < COUPLING_MAX_BOUND_MM and err_mm.mean() < COUPLING_MEAN_BOUND_MM
    assert not tt.upper.any() and np.abs(delta[oral.upper_teeth]).max() == 0  # ICT agrees
    _pairwise_preserved(mesh.vertices[oral.lower_teeth], tt.lower[0], 1e-9)


def test_jaw_coupling_with_detected_landmarks(ict_dir: Path):
    """The same check with the MediaPipe landmarks the rig will really use. Their inner lower
    lip (lm14, lm87) lands on ICT's upper incisors, so the oral vertices are excluded."""
    mesh = ict_welded(ict_dir)
    lm = ict_detected_landmarks(ict_dir)
    wm = mesh.corner_maps[0]
    oral = find_oral_geometry(mesh, lm)
    assert set(oral.upper_teeth.tolist()) == set(wm[UPPER_TEETH].tolist())
    assert set(oral.lower_teeth.tolist()) == set(wm[LOWER_TEETH].tolist())
    delta = np.zeros_like(mesh.vertices)
    delta[wm] = ict_delta(ict_dir, "jawOpen")
    neutral = jaw_landmark_points(mesh.vertices, mesh.faces, lm, exclude_vertices=oral.vertices)
    moved = jaw_landmark_points(mesh.vertices, mesh.faces, lm, delta[None],
                                exclude_vertices=oral.vertices)
    assert np.isnan(neutral).any()  # some lower-lip rays did hit teeth
    tt = teeth_targets(mesh.vertices[oral.upper_teeth], mesh.vertices[oral.lower_teeth],
                       mesh.vertices[oral.tongue], neutral, moved)
    err_mm = np.linalg.norm(tt.lower[0] - delta[oral.lower_teeth], axis=1) * 10
    print(f"\nICT jawOpen coupling, detected landmarks: max {err_mm.max():.2f} mm, "
          f"mean {err_mm.mean():.2f} mm")
    assert err_mm.max() < COUPLING_MAX_BOUND_MM and err_mm.mean() < COUPLING_MEAN_BOUND_MM
    parts = build_inner_mouth(lm)
    _check_inserted(parts, lm, mesh.vertices.min(0), mesh.vertices.max(0))


def test_only_jaw_controls_move_the_teeth(ict_dir: Path):
    """With control names, lip controls (which move the lower-lip and chin skin) leave the teeth
    still, as in ICT; without, mouthClose's Kabsch would lift them by centimetres."""
    mesh = ict_welded(ict_dir)
    lm = ict_detected_landmarks(ict_dir)
    wm = mesh.corner_maps[0]
    oral = find_oral_geometry(mesh, lm)
    names = ("jawLeft", "jawForward", "mouthClose", "mouthShrugLower")
    deltas = np.zeros((len(names),) + mesh.vertices.shape)
    for k, name in enumerate(names):
        deltas[k][wm] = ict_delta(ict_dir, name)
    kw = dict(exclude_vertices=oral.vertices)
    neutral = jaw_landmark_points(mesh.vertices, mesh.faces, lm, **kw)
    moved = jaw_landmark_points(mesh.vertices, mesh.faces, lm, deltas, **kw)
    args = (mesh.vertices[oral.upper_teeth], mesh.vertices[oral.lower_teeth],
            mesh.vertices[oral.tongue], neutral, moved)
    gated = teeth_targets(*args, controls=names)
    err_mm = np.linalg.norm(gated.lower - deltas[:, oral.lower_teeth], axis=2) * 10
    assert err_mm[:2].mean(1).max() < 2.0 and err_mm[:2].max() < 3.0  # jaw: ~1.5 mm mean
    assert not gated.lower[2:].any() and np.abs(deltas[2:, oral.lower_teeth]).max() < 1e-3
    ungated = teeth_targets(*args)
    assert np.linalg.norm(ungated.lower[2], axis=1).mean() > 10 * 0.1  # > 1 cm for mouthClose
    with pytest.raises(ValueError):
        teeth_targets(*args, controls=names[:2])


def test_find_oral_geometry_on_procedural_mouth(ict_dir: Path):
    """Detection on another layout: ICT's skin with its oral geometry stripped, plus our
    inserted parts as separate primitives (per-tooth components, gum tubes, a tongue, a bag)."""
    v, f = ict_neutral(ict_dir)
    keep = ((f < 14062) | (f >= 21451)).all(1)
    lm = ict_detected_landmarks(ict_dir)
    parts = build_inner_mouth(lm)
    prims = [Primitive(positions=v, triangles=f[keep])] + [p.to_primitive() for p in parts]
    mesh = weld(Asset(path=Path("m.obj"), format="obj", primitives=prims))
    free = LandmarkSet(points=lm.points, face=np.full(478, -1), bary=lm.bary,
                       confidence=lm.confidence, up=lm.up, forward=lm.forward,
                       head_height=lm.head_height)
    oral = find_oral_geometry(mesh, free)
    expect = {"gums_upper": "upper_teeth", "teeth_upper": "upper_teeth",
              "gums_lower": "lower_teeth", "teeth_lower": "lower_teeth", "tongue": "tongue"}
    for k, part in enumerate(parts):
        ids = set(mesh.corner_maps[k + 1].tolist())
        if part.role in expect:
            assert ids <= set(getattr(oral, expect[part.role]).tolist()), part.role
        else:  # the bag spans both jaws and is blended
            assert ids <= set(oral.bag.tolist()) | set(oral.mixed.tolist())


def _check_inserted(parts, lm: LandmarkSet, lo: np.ndarray, hi: np.ndarray) -> None:
    left, up, fwd = head_axes(lm.up, lm.forward)
    lip_front = float(np.min(lm.points[[0, 17]] @ fwd))
    inner = float(np.mean(lm.points[[13, 14]] @ fwd))
    assert [p.role for p in parts] == ["mouth_bag", "gums_upper", "teeth_upper", "gums_lower",
                                       "teeth_lower", "tongue"]
    for p in parts:
        assert p.positions.shape[1] == 3 and p.triangles.max() < len(p.positions)
        assert np.isfinite(p.positions).all() and np.isfinite(p.normals).all()
        assert p.colors.shape == (len(p.positions), 4) and p.jaw_weight.shape == (len(p.positions),)
        along = p.positions @ fwd
        assert along.max() < lip_front and along.max() < inner, p.name  # behind the lips
        assert (p.positions >= lo).all() and (p.positions <= hi).all(), p.name  # inside the head
    w = {p.role: p.jaw_weight for p in parts}
    assert not w["teeth_upper"].any() and (w["teeth_lower"] == 1).all() and (w["tongue"] == 1).all()
    assert w["mouth_bag"].min() == 0 and w["mouth_bag"].max() == 1
    # upper teeth above the lower ones
    top = {p.role: p.positions @ up for p in parts}
    assert top["teeth_upper"].mean() > top["teeth_lower"].mean()


def test_build_inner_mouth_on_ict(ict_dir: Path):
    mesh = ict_welded(ict_dir)
    lm = ict_landmarks(ict_dir, mesh)
    parts = build_inner_mouth(lm)
    _check_inserted(parts, lm, mesh.vertices.min(0), mesh.vertices.max(0))
    # the inserted lower teeth follow ICT's jawOpen rigidly
    delta = np.zeros_like(mesh.vertices)
    delta[mesh.corner_maps[0]] = ict_delta(ict_dir, "jawOpen")
    neutral = jaw_landmark_points(mesh.vertices, mesh.faces, lm)
    r, t = lower_jaw_rigid_motion(
        neutral, jaw_landmark_points(mesh.vertices, mesh.faces, lm, delta[None])[0])
    lower = next(p for p in parts if p.role == "teeth_lower")
    d = rigid_deltas(lower.positions, r[None], t[None], lower.jaw_weight)[0]
    _pairwise_preserved(lower.positions, d, 1e-9)
    assert np.linalg.norm(d, axis=1).max() > 2.0  # it opens by centimetres
    tongue = next(p for p in parts if p.role == "tongue")
    out = tongue_out_target(tongue.positions, lm.up, lm.forward, lip_front=lm.points[0])
    assert ((tongue.positions + out) @ lm.forward).max() > lm.points[0] @ lm.forward


def test_build_inner_mouth_on_rotated_scaled_head(ict_dir: Path):
    v, _ = ict_neutral(ict_dir)
    base = ict_landmarks(ict_dir, ict_welded(ict_dir))
    rot, s, shift = random_rotation(11), 12.5, np.array([0.3, 1.0, -2.0])
    lm = LandmarkSet(points=s * base.points @ rot.T + shift, face=base.face, bary=base.bary,
                     confidence=base.confidence, up=rot @ base.up, forward=rot @ base.forward,
                     head_height=s * base.head_height)
    parts = build_inner_mouth(lm)
    ref = build_inner_mouth(base)
    for p, q in zip(parts, ref):
        assert np.allclose(p.positions, s * q.positions @ rot.T + shift, atol=1e-6 * s)
    world = s * v @ rot.T + shift
    fr = mouth_frame(lm)
    local = fr.to_local(world)
    for p in parts:  # inside the head's bbox in the head frame
        pl = fr.to_local(p.positions)
        assert (pl >= local.min(0)).all() and (pl <= local.max(0)).all()


def test_inner_mouth_needs_lips(ict_dir: Path):
    lm = ict_landmarks(ict_dir, ict_welded(ict_dir))
    lm.points[[13, 14, 78, 308]] = np.nan
    with pytest.raises(LandmarkError):
        build_inner_mouth(lm)


def test_oral_geometry_absent_on_face_only_mesh(ict_dir: Path):
    v, f = ict_neutral(ict_dir)
    keep = (f < 14062).all(1)  # skin, head, mouth socket, eye sockets only
    mesh = weld(Asset(path=Path("face.obj"), format="obj",
                      primitives=[Primitive(positions=v, triangles=f[keep])]))
    lm = ict_landmarks(ict_dir, ict_welded(ict_dir))
    lm.face[:] = -1
    oral = find_oral_geometry(mesh, lm)
    # the teeth's vertices are still there but unused by any face: not oral geometry
    assert oral.empty
