"""Blinks that close on wide eyes (``prior.lids``) without the eyeball coming through the lid
(``rig.lid_follow.blink_clear_of_eyes``): real MediaPipe landmarks on the example heads."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from toporig_cli.core.weld import weld
from toporig_cli.io import load_asset
from toporig_cli.prior.lids import MAX_GAIN, opens_wider, pair_gains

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
    """The cartoon's lid gap is 1.4x the template's: its carried blinks left 0.5-0.6 cm open
    and are lengthened about 2x; examples/head.glb's eyes open as the template's: not at all."""
    pytest.importorskip("mediapipe")
    cartoon = _blink_lengths(EXAMPLES / "cartoon.glb")
    head = _blink_lengths(EXAMPLES / "head.glb")
    print("cartoon", cartoon, "head", head)
    assert min(cartoon) > 1.6
    assert np.allclose(head, 1.0)


def test_lengthened_blinks_keep_the_lids_off_the_eyeballs() -> None:
    """The whole rig on the cartoon: at full weight no lid vertex that was outside its
    eyeball ends inside it (the eye's surface ray-cast, cornea included)."""
    pytest.importorskip("mediapipe")
    from toporig_cli.rig.gaze import find_eyes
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



def test_closed_lids_cover_the_cornea() -> None:
    """The cartoon's bulging corneas: at full weight the shut lid hides the iris in a front view
    of each eye but for a slit at the outer corner where the lids do not meet (measured: 272
    of the right iris's 9,200 neutral pixels and 27 of the left's 7,977; before the lid was
    wrapped over the eye, a lens-shaped hole through the right lid showed 1,270)."""
    pytest.importorskip("mediapipe")
    from toporig_cli.landmarks.render import RayTarget, frame_mesh
    from toporig_cli.rig.cavity import EYE_LOOPS
    from toporig_cli.rig.eyeball import IRIS_ANGLE_DEG
    from toporig_cli.rig.gaze import find_eyes
    from toporig_cli.rig.pipeline import RigOptions, rig_asset

    res = rig_asset(load_asset(EXAMPLES / "cartoon.glb"), None,
                    RigOptions(controls=("eyeBlink_L", "eyeBlink_R")))
    mesh, lm = res.welded, res.landmarks
    v, f = mesh.vertices, mesh.faces
    counts = {}
    for eye in find_eyes(mesh, lm):
        loop = lm.points[list(EYE_LOOPS[0 if eye.suffix == "_R" else 1])]
        cam = frame_mesh(v, lm.up, lm.forward, 0.0, width=256, height=256, margin=1.6,
                         focus=loop[np.isfinite(loop).all(1)])
        px = np.stack(np.meshgrid(np.arange(256) + 0.5, np.arange(256) + 0.5), -1)
        origins, dirs = cam.pixel_rays(px.reshape(-1, 2))
        axis = eye.iris_center - eye.center
        axis /= np.linalg.norm(axis)
        is_eye = np.zeros(len(v), bool)
        is_eye[eye.vertices] = True

        def iris_pixels(w: float) -> int:
            moved = v + w * res.deltas[res.names.index("eyeBlink" + eye.suffix)]
            face, _, hit = RayTarget(moved, f).intersect(origins, dirs)
            on_eye = face >= 0
            on_eye[on_eye] = is_eye[f[face[on_eye]]].all(1)
            rel = hit[on_eye] - eye.center
            cos = rel @ axis / np.linalg.norm(rel, axis=1)
            return int((cos > np.cos(np.radians(IRIS_ANGLE_DEG))).sum())

        counts[eye.side] = (iris_pixels(0.0), iris_pixels(1.0))
    print("iris pixels (neutral, shut)", counts)
    assert all(neutral > 1000 and shut < 0.05 * neutral for neutral, shut in counts.values())
