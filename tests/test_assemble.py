"""rig.assemble: each named target is the sum of its sources, with the parts the rig added."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from toporig_cli.landmarks.schema import NUM_LANDMARKS, LandmarkSet
from toporig_cli.rig.assemble import HeadParts, JawMotion, assemble_targets
from toporig_cli.rig.targets import ExtraPrimitive

V = 6


def _landmarks() -> LandmarkSet:
    points = np.full((NUM_LANDMARKS, 3), np.nan)
    points[0] = [0.0, 0.0, 1.0]  # upper lip front, where tongueOut aims
    return LandmarkSet(points=points, face=np.full(NUM_LANDMARKS, -1),
                       bary=np.zeros((NUM_LANDMARKS, 3)),
                       confidence=np.zeros(NUM_LANDMARKS), up=np.array([0.0, 1.0, 0.0]),
                       forward=np.array([0.0, 0.0, 1.0]), head_height=1.0)


def _case(mouth_parts=()):
    rng = np.random.default_rng(0)
    controls = ["browInnerUp_L", "browInnerUp_R", "jawOpen"]
    learned = rng.normal(size=(len(controls), V, 3)).astype(np.float32)
    rot = np.tile(np.eye(3), (3, 1, 1))
    trans = np.zeros((3, 3))
    trans[2] = [0.0, -0.5, 0.1]  # jawOpen moves the jaw down
    parts = HeadParts(eyes=[], eye_ids=np.zeros(0, np.int64), oral=None,
                      oral_ids=np.zeros(0, np.int64), mouth_parts=list(mouth_parts))
    mesh = SimpleNamespace(vertices=rng.normal(size=(V, 3)))
    return controls, learned, JawMotion(rot, trans), parts, mesh


def test_names_sum_their_sources_and_carry_their_jaw_motion() -> None:
    controls, learned, jaw, parts, mesh = _case()
    names = ["browInnerUp", "jawOpen", "tongueOut"]
    sources = [("browInnerUp_L", "browInnerUp_R"), ("jawOpen",), ()]
    info: dict = {}
    out = assemble_targets(names, sources, learned, controls, jaw, {}, parts, mesh, _landmarks(),
                           {}, None, info)
    assert out.deltas.shape == (3, V, 3) and out.deltas.dtype == np.float32
    np.testing.assert_allclose(out.deltas[0], learned[0] + learned[1], rtol=1e-6)
    np.testing.assert_array_equal(out.deltas[1], learned[2])
    # two sources: no single jaw motion; one learned source: its own
    np.testing.assert_array_equal(out.jaw_translations[0], 0.0)
    np.testing.assert_array_equal(out.jaw_translations[1], jaw.translations[2])
    # no tongue anywhere: tongueOut is empty and says so
    assert not out.deltas[2].any()
    assert info["tongueOut"].startswith("no tongue")
    assert info["gaze"] == "rigid eyeballs"
    assert out.extras == []


def test_inserted_parts_follow_the_jaw_and_the_tongue_comes_out() -> None:
    teeth = ExtraPrimitive("teeth_lower", np.array([[0.0, -0.2, 0.5], [0.1, -0.2, 0.5]]),
                           np.zeros((0, 3), np.int64), role="teeth_lower",
                           jaw_weight=np.ones(2))
    tongue = ExtraPrimitive("tongue", np.array([[0.0, -0.1, 0.3], [0.0, -0.1, 0.2]]),
                            np.zeros((0, 3), np.int64), role="tongue", jaw_weight=np.zeros(2))
    controls, learned, jaw, parts, mesh = _case([teeth, tongue])
    names = ["browInnerUp_L", "jawOpen", "tongueOut"]
    sources = [("browInnerUp_L",), ("jawOpen",), ()]
    info: dict = {}
    out = assemble_targets(names, sources, learned, controls, jaw, {}, parts, mesh, _landmarks(),
                           {}, None, info)
    assert [x.name for x in out.extras] == ["teeth_lower", "tongue"]
    t_d, g_d = out.extras[0].deltas, out.extras[1].deltas
    assert t_d.shape == (3, 2, 3)
    np.testing.assert_allclose(t_d[1], np.tile(jaw.translations[2], (2, 1)), atol=1e-7)
    assert not t_d[0].any()  # a brow does not move the jaw
    assert not g_d[1].any()  # the tongue has jaw weight 0 here
    assert (g_d[2] @ np.array([0.0, 0.0, 1.0]) > 0).all()  # tongueOut: forward, out of the mouth
    assert "tongueOut" not in info
