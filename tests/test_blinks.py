"""Blinks that close on wide eyes (``prior.lids``) without the eyeball coming through the lid
(``rig.lid_follow.blink_clear_of_eyes``): real MediaPipe landmarks on the example heads."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from toporig_cli.core.weld import weld
from toporig_cli.io import load_asset
from toporig_cli.prior.lids import MAX_GAIN, gain_across_eye, opens_wider, pair_gains

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def test_pair_gains_lengthen_to_the_templates_remaining_gap() -> None:
    """gain = (neutral gap - template's remaining gap) / travel, clipped to [1, MAX_GAIN];
    NaN where the blink does not close the pair at all. Only an eye opening more than WIDER
    times the template's is lengthened."""
    g0 = np.array([1.0, 1.0, 1.0, 0.5])
    g1 = np.array([0.5, 0.9, 0.05, 0.6])
    t1 = np.full(4, 0.1)
    got = pair_gains((g0, g1), (np.ones(4), t1))
    assert got[0] == pytest.approx(1.8)
    assert got[1] == MAX_GAIN and got[2] == 1.0 and np.isnan(got[3])
    assert opens_wider((1.4 * np.ones(3), None), (np.ones(3), None))
    # across the eye: the pairs' gains interpolated in x, never under the median, flat beyond
    lm = np.zeros((478, 3))
    pairs = ((1, 2), (3, 4), (5, 6))
    lm[[1, 2, 3, 4, 5, 6], 0] = [0.0, 0.0, 1.0, 1.0, 2.0, 2.0]
    across = gain_across_eye(np.array([-1.0, 0.0, 0.5, 1.0, 2.0, 3.0]), lm, pairs,
                             np.array([1.2, 2.4, 1.5]), 1.5)
    assert np.allclose(across, [1.5, 1.5, 1.8, 2.4, 1.5, 1.5])
    assert not opens_wider((np.array([1.4, 1.2, 1.2]), None), (np.ones(3), None))


def _blink_lengths(path: Path) -> tuple[float, float]:
    """Largest blink displacement with ``close_lids`` over without, per eye (L, R)."""
    from dataclasses import replace

    from toporig_cli.landmarks.pipeline import detect_landmarks
    from toporig_cli.prior.expressions import PriorConfig, transfer_expressions

    mesh = weld(load_asset(path))
    lm = detect_landmarks(mesh.vertices, mesh.faces)
    names = ("eyeBlink_L", "eyeBlink_R")
    on = transfer_expressions(mesh.vertices, mesh.faces, lm.points, names).deltas
    off = transfer_expressions(mesh.vertices, mesh.faces, lm.points, names, None,
                               replace(PriorConfig(), close_lids=False)).deltas
    return tuple((np.linalg.norm(on, axis=2).max(1) / np.linalg.norm(off, axis=2).max(1)).tolist())


def test_wide_cartoon_eyes_get_longer_blinks_and_the_example_head_about_its_own() -> None:
    """The cartoon's lids open wider than the template's: its carried blinks would leave the
    eyes open and are lengthened 1.5-1.6x (about 2x before its eye contours were detected with
    the eyes shrunk to human size, ``landmarks.eye_scale``); examples/head.glb's eyes open as
    the template's: not at all."""
    pytest.importorskip("mediapipe")
    cartoon = _blink_lengths(EXAMPLES / "cartoon.glb")
    head = _blink_lengths(EXAMPLES / "head.glb")
    print("cartoon", cartoon, "head", head)
    assert min(cartoon) > 1.4
    assert np.allclose(head, 1.0)


def test_the_cartoons_shut_blinks_keep_the_lids_off_the_eyeballs() -> None:
    """The whole rig on the cartoon (its wide-eyed blinks turned shut, ``rig.lid_shut``): at
    full weight no lid vertex that was outside its eyeball ends inside it (the eye's surface
    ray-cast, cornea included)."""
    pytest.importorskip("mediapipe")
    from toporig_cli.rig.eyes import find_eyes
    from toporig_cli.rig.lid_follow import lid_penetration
    from toporig_cli.rig.pipeline import RigOptions, rig_asset

    res = rig_asset(load_asset(EXAMPLES / "cartoon.glb"), None,
                    RigOptions(controls=("eyeBlink_L", "eyeBlink_R")))
    mesh, lm = res.welded, res.landmarks
    eyes = find_eyes(mesh, lm)
    assert len(eyes) == 2
    for eye in eyes:
        name = "eyeBlink" + eye.suffix
        d = res.deltas[res.names.index(name)]
        assert lid_penetration(d, eye, mesh.vertices, lm.up, lm.forward, None, name) < 1e-6



@pytest.fixture(scope="module")
def cartoon_blinks():
    """The cartoon's two blinks as `rig` ships them, and per eye a front-view camera's rays."""
    pytest.importorskip("mediapipe")
    from toporig_cli.eval.lid_closure import eye_rays
    from toporig_cli.rig.eyes import find_eyes
    from toporig_cli.rig.pipeline import RigOptions, rig_asset

    res = rig_asset(load_asset(EXAMPLES / "cartoon.glb"), None,
                    RigOptions(controls=("eyeBlink_L", "eyeBlink_R")))
    mesh, lm = res.welded, res.landmarks
    views = [(eye, *eye_rays(mesh.vertices, lm, eye)) for eye in find_eyes(mesh, lm)]
    return res, views


def _first_hits(res, eye, origins, dirs, w: float):
    """The blink of ``eye``'s side at weight ``w``: (moved vertices, eye-face mask, face hit,
    hit points) of the rays."""
    from toporig_cli.eval.lid_closure import first_hits

    delta = res.deltas[res.names.index("eyeBlink" + eye.suffix)]
    return first_hits(res.welded.vertices, res.welded.faces, eye, delta, w, origins, dirs)


def test_closed_lids_cover_the_cornea(cartoon_blinks) -> None:
    """The cartoon's bulging corneas: at full weight the shut lid hides the iris in a front view
    of each eye but for a slit at the outer corner where the lids do not meet (measured: none
    of the right iris's 9,200 neutral pixels and 167 of the left's 7,977; 383 on the right
    before its blink was lengthened more toward the inner corner; before the lid was wrapped
    over the eye, a lens-shaped hole through the right lid showed 1,270)."""
    from toporig_cli.rig.eyeball import IRIS_ANGLE_DEG

    res, views = cartoon_blinks
    counts = {}
    for eye, origins, dirs in views:
        axis = eye.iris_center - eye.center
        axis /= np.linalg.norm(axis)

        def iris_pixels(w: float) -> int:
            moved, eye_face, face, hit = _first_hits(res, eye, origins, dirs, w)
            on_eye = face >= 0
            on_eye[on_eye] = eye_face[face[on_eye]]
            drawn_back = moved[eye.vertices[0]] - res.welded.vertices[eye.vertices[0]]
            rel = hit[on_eye] - (eye.center + drawn_back)
            cos = rel @ axis / np.linalg.norm(rel, axis=1)
            return int((cos > np.cos(np.radians(IRIS_ANGLE_DEG))).sum())

        counts[eye.side] = (iris_pixels(0.0), iris_pixels(1.0))
    print("iris pixels (neutral, shut)", counts)
    assert all(neutral > 1000 and shut < 0.05 * neutral for neutral, shut in counts.values())


def test_the_cartoons_blinks_are_turned_shut_and_neither_fold_nor_tear(cartoon_blinks) -> None:
    """The cartoon's eyes open 1.4x as wide as the template's. The rig turns their upper lids
    shut (``rig.lid_shut``) instead of lengthening the carried blinks, which tore both (edges
    of 3.5-5 mm stretched by 7-15 mm)."""
    from toporig_cli.eval.metrics import folded_or_torn, mm_scale

    res, _ = cartoon_blinks
    rebuilt = {e["side"]: e.get("blink_rebuilt_open") for e in res.info["eyes"]}
    assert all(share and share > 0.1 for share in rebuilt.values()), rebuilt
    scale = mm_scale(res.landmarks.head_height)
    for name in ("eyeBlink_L", "eyeBlink_R"):
        d = res.deltas[res.names.index(name)]
        assert not folded_or_torn(res.welded.vertices, res.welded.faces, d, scale), name


def test_the_eye_stays_behind_the_lid_all_through_a_blink(cartoon_blinks) -> None:
    """A morph target moves the lid along a straight line, which would cut through the round
    eye; the blink draws its eye back (``blink_recess``), so at half and three-quarter weight
    no front-view pixel shows the eye with lid skin just behind it (measured: 0 and 0 px per
    eye; without the recess 1,321 / 914 px left and 1,843 / 1,408 px right)."""
    from toporig_cli.landmarks.render import RayTarget

    res, views = cartoon_blinks
    recess = {e["side"]: e.get("blink_recess", 0.0) for e in res.info["eyes"]}
    assert all(0.1 < r <= 0.4 for r in recess.values()), recess
    for eye, origins, dirs in views:
        for w in (0.5, 0.75):
            moved, eye_face, face, hit = _first_hits(res, eye, origins, dirs, w)
            on = face >= 0
            on[on] = eye_face[face[on]]
            skin, _, behind = RayTarget(moved, res.welded.faces[~eye_face]).intersect(
                hit[on] + 1e-4 * eye.radius * dirs[on], dirs[on])
            poke = (skin >= 0) & (np.linalg.norm(behind - hit[on], axis=1) < 0.3 * eye.radius)
            assert poke.sum() < 30, (eye.side, w, int(poke.sum()))


def test_blink_recess_keeps_a_sweeping_lid_outside_a_round_eye() -> None:
    """A lid patch sweeping 70 deg over a unit eye: each vertex shut where the eye's surface
    carries it, but its straight path cuts up to 1 - 1.05 cos 35 deg = 0.14 radii deep halfway.
    The recess draws the eye back along its axis until (all but the last few per cent of) that
    depth is gone; a short sweep, whose chord clears the eye, gets none."""
    import trimesh

    from toporig_cli.rig.eyes import Eye
    from toporig_cli.rig.blinks import RECESS_WEIGHTS, blink_recess

    ball = trimesh.creation.icosphere(4)
    th, ph = np.meshgrid(np.radians(np.linspace(20, 40, 6)), np.radians(np.linspace(-30, 30, 7)),
                         indexing="ij")
    lid = 1.05 * np.stack([np.cos(th) * np.sin(ph), np.sin(th), np.cos(th) * np.cos(ph)],
                          -1).reshape(-1, 3)

    def turn(deg: float) -> np.ndarray:  # about +x: the front of the eye turns down
        a = np.radians(deg)
        return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])

    grid = np.arange(42).reshape(6, 7)
    quads = np.stack([grid[:-1, :-1], grid[1:, :-1], grid[1:, 1:], grid[:-1, 1:]], -1).reshape(-1, 4)
    lid_faces = np.r_[quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]] + len(ball.vertices)
    v = np.r_[ball.vertices, lid]
    faces = np.r_[ball.faces, lid_faces]
    eye = Eye("left", np.arange(len(ball.vertices)), (0,), np.zeros(3), 1.0, np.array([0, 0, 1.0]))
    delta = np.zeros_like(v)
    delta[len(ball.vertices):] = lid @ turn(70.0).T - lid
    shift = blink_recess(delta, eye, v, faces, eye.vertices)
    assert shift[2] < -0.1 and abs(shift[0]) < 1e-9 and abs(shift[1]) < 1e-9

    def deepest(back: np.ndarray) -> float:
        return max((1.0 - np.linalg.norm(lid + w * delta[len(ball.vertices):] - w * back,
                                         axis=1)).max() for w in RECESS_WEIGHTS)

    assert deepest(np.zeros(3)) > 0.12 and deepest(shift) < 0.04  # within RECESS_SLACK
    delta[len(ball.vertices):] = lid @ turn(14.0).T - lid  # its chord stays outside
    assert not blink_recess(delta, eye, v, faces, eye.vertices).any()


def test_the_shut_lid_is_pushed_only_out_of_the_drawn_back_eye() -> None:
    """A lid patch sweeping 70 deg over a unit eye and shut 0.05 radii inside it: pushed out of
    the still eye it moves up to 0.08 (depth + clearance), a plate standing out of the blink;
    the blink draws the eye back first, so it moves at most half that, and still ends outside
    the drawn-back eye."""
    import trimesh

    from toporig_cli.rig.blinks import hold_eyes
    from toporig_cli.rig.eyes import Eye
    from toporig_cli.rig.lid_follow import blink_clear_of_eyes

    ball = trimesh.creation.icosphere(4)
    th, ph = np.meshgrid(np.radians(np.linspace(20, 40, 6)), np.radians(np.linspace(-30, 30, 7)),
                         indexing="ij")
    unit = np.stack([np.cos(th) * np.sin(ph), np.sin(th), np.cos(th) * np.cos(ph)],
                    -1).reshape(-1, 3)
    a = np.radians(70.0)
    down = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    grid = np.arange(42).reshape(6, 7)
    quads = np.stack([grid[:-1, :-1], grid[1:, :-1], grid[1:, 1:], grid[:-1, 1:]],
                     -1).reshape(-1, 4)
    n = len(ball.vertices)
    v = np.r_[ball.vertices, 1.05 * unit]
    faces = np.r_[ball.faces, np.r_[quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]] + n]
    eye = Eye("left", np.arange(n), (0,), np.zeros(3), 1.0, np.array([0, 0, 1.0]))
    blink = np.zeros_like(v)
    blink[n:] = 0.95 * unit @ down.T - v[n:]

    still = blink_clear_of_eyes({"eyeBlink_L": blink}, [eye], v, faces)["eyeBlink_L"]
    learned = blink[None].astype(np.float32)
    shift = hold_eyes(learned, ("eyeBlink_L",), [eye], v, faces).recess["eyeBlink_L"][1]
    push_still = np.linalg.norm(still[n:] - blink[n:], axis=1).max()
    push = np.linalg.norm(learned[0, n:] - blink[n:], axis=1).max()
    print("push against the still eye", push_still, "against the drawn-back one", push,
          "recess", shift)
    assert shift[2] < -0.05 and push_still > 0.07 and push < 0.5 * push_still
    assert np.linalg.norm(v[n:] + learned[0, n:] - shift, axis=1).min() > 0.99
