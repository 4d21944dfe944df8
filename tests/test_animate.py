"""``toporig animate``: captures the test writes -> animated GLB, checked by the Khronos validator
and read back with pygltflib (tests/readback.py) against the capture's own numbers."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from rig_assets import make_rigged_head
from readback import accessor, load
from toporig_cli.animate.anim import gaze_weights, head_quaternions, quat_matrices
from toporig_cli.animate.capture import read_capture
from toporig_cli.cli.app import app
from toporig_cli.controls import ARKIT_NAMES, GAZE, ICT_NAMES, arkit_sources
from toporig_cli.errors import InputError

runner = CliRunner()
LIVE_LINK_ORDER = (
    "EyeBlinkLeft EyeLookDownLeft EyeLookInLeft EyeLookOutLeft EyeLookUpLeft EyeSquintLeft "
    "EyeWideLeft EyeBlinkRight EyeLookDownRight EyeLookInRight EyeLookOutRight EyeLookUpRight "
    "EyeSquintRight EyeWideRight JawForward JawRight JawLeft JawOpen MouthClose MouthFunnel "
    "MouthPucker MouthRight MouthLeft MouthSmileLeft MouthSmileRight MouthFrownLeft "
    "MouthFrownRight MouthDimpleLeft MouthDimpleRight MouthStretchLeft MouthStretchRight "
    "MouthRollLower MouthRollUpper MouthShrugLower MouthShrugUpper MouthPressLeft "
    "MouthPressRight MouthLowerDownLeft MouthLowerDownRight MouthUpperUpLeft MouthUpperUpRight "
    "BrowDownLeft BrowDownRight BrowInnerUp BrowOuterUpLeft BrowOuterUpRight CheekPuff "
    "CheekSquintLeft CheekSquintRight NoseSneerLeft NoseSneerRight TongueOut").split()
"""The column order of Live Link Face's CSV export (ARKit's blendShape enumeration order)."""
EYE_HEAD = ("HeadYaw", "HeadPitch", "HeadRoll", "LeftEyeYaw", "LeftEyePitch", "LeftEyeRoll",
            "RightEyeYaw", "RightEyePitch", "RightEyeRoll")


def _validator_ok() -> bool:
    from toporig_cli.export.validate import ValidatorMissing, find_validator

    try:
        find_validator()
    except ValidatorMissing:
        return False
    return True


needs_validator = pytest.mark.skipif(not _validator_ok(), reason="node or the gltf-validator npm "
                                     "package is missing (npm ci --prefix tools/validator)")


@pytest.fixture(scope="module")
def rigged(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_rigged_head(tmp_path_factory.mktemp("rig") / "head.glb", 16, 24)


def live_link_csv(path: Path, frames: int = 20, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Write a Live Link Face CSV at 60 fps crossing a second boundary; returns (times (T,),
    values (T, 52 + 9)) as written."""
    rng = np.random.default_rng(seed)
    vals = np.round(rng.uniform(0, 1, (frames, 52)), 4)
    rot = np.round(rng.uniform(-0.3, 0.3, (frames, 9)), 4)
    header = ["Timecode", "BlendShapeCount"] + LIVE_LINK_ORDER
    header += list(EYE_HEAD)
    lines = [",".join(header)]
    for i in range(frames):
        ff = 50 + i
        sec, ff = 5 + ff // 60, ff % 60
        tc = f"14:22:{sec:02d}:{ff:02d}.000"
        lines.append(",".join([tc, "61"] + [f"{v:.4f}" for v in vals[i]] +
                              [f"{v:.4f}" for v in rot[i]]))
    path.write_text("\n".join(lines) + "\n")
    return np.arange(frames) / 60.0, np.c_[vals, rot]


def _animation(out: Path) -> tuple[dict, np.ndarray, dict[str, np.ndarray]]:
    """(gltf, sampler times, {path: output}) of the toporig animation, through pygltflib."""
    g = load(out)
    anim = next(a for a in g.animations if a.name == "toporig_capture")
    outputs = {}
    times = None
    for ch in anim.channels:
        s = anim.samplers[ch.sampler]
        assert s.interpolation == "LINEAR"
        t = accessor(g, s.input)[:, 0]
        times = t if times is None else times
        np.testing.assert_array_equal(t, times)
        outputs[ch.target.path] = accessor(g, s.output)
    return g, times, outputs


@needs_validator
def test_live_link_csv_end_to_end(rigged: Path, tmp_path: Path) -> None:
    from toporig_cli.export.validate import validate_gltf

    cap_path = tmp_path / "take.csv"
    times, vals = live_link_csv(cap_path)
    out = tmp_path / "anim.glb"
    res = runner.invoke(app, ["animate", str(rigged), str(cap_path), "-o", str(out)])
    assert res.exit_code == 0, res.output
    report = validate_gltf(out)
    assert report["issues"]["numErrors"] == 0, report["issues"]["messages"][:5]
    g, t, outputs = _animation(out)
    np.testing.assert_array_equal(t, times.astype(np.float32))
    w = outputs["weights"].reshape(len(times), -1)
    names = g.meshes[0].extras["targetNames"]
    assert list(names) == list(ICT_NAMES)
    col = {a[0].lower() + a[1:]: j for j, a in enumerate(LIVE_LINK_ORDER)}
    assert sorted(col) == sorted(ARKIT_NAMES)
    for arkit in ARKIT_NAMES:
        for ict in arkit_sources(arkit):
            if ict in GAZE:
                continue
            np.testing.assert_array_equal(w[:, names.index(ict)],
                                          vals[:, col[arkit]].astype(np.float32))
    # gaze from the eye columns (yaw > 0 = toward the subject's left = out for the left eye)
    eyes = vals[:, 52 + 3:].reshape(-1, 2, 3)
    gz = gaze_weights(eyes)
    for j, name in enumerate(GAZE):
        np.testing.assert_allclose(w[:, names.index(name)], gz[:, j], atol=1e-6)
    left_yaw = np.degrees(eyes[:, 0, 0])
    np.testing.assert_allclose(w[:, names.index("eyeLookOut_L")],
                               np.clip(left_yaw / 35.0, 0, 1), atol=1e-6)
    # head rotation on the new root node, about the neck pivot
    head = vals[:, 52:55]
    np.testing.assert_allclose(outputs["rotation"], head_quaternions(head), atol=1e-6)
    root = g.scenes[g.scene or 0].nodes
    assert len(root) == 1 and g.nodes[root[0]].name == "toporig_head"
    r = quat_matrices(outputs["rotation"])
    assert np.allclose(np.linalg.det(r), 1, atol=1e-5)


@needs_validator
def test_json_weights_and_resample(rigged: Path, tmp_path: Path) -> None:
    from toporig_cli.export.validate import validate_gltf

    times = [0.0, 0.1, 0.25, 0.5]
    doc = {"times": times, "weights": {"jawOpen": [0, 0.5, 1, 0.2], "browInnerUp": [0, 1, 0, 1],
                                       "mouthSmile_L": [0.1, 0.2, 0.3, 0.4]}}
    cap = tmp_path / "w.json"
    cap.write_text(json.dumps(doc))
    out = tmp_path / "json.glb"
    res = runner.invoke(app, ["animate", str(rigged), str(cap), "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert validate_gltf(out)["issues"]["numErrors"] == 0
    g, t, outputs = _animation(out)
    np.testing.assert_array_equal(t, np.float32(times))
    w = outputs["weights"].reshape(len(times), -1)
    np.testing.assert_array_equal(w[:, ICT_NAMES.index("jawOpen")], np.float32([0, .5, 1, .2]))
    for half in ("browInnerUp_L", "browInnerUp_R"):
        np.testing.assert_array_equal(w[:, ICT_NAMES.index(half)], np.float32([0, 1, 0, 1]))
    assert "rotation" not in outputs
    untouched = [j for j, n in enumerate(ICT_NAMES)
                 if n not in ("jawOpen", "browInnerUp_L", "browInnerUp_R", "mouthSmile_L")]
    assert not w[:, untouched].any()
    # --fps resamples linearly; --smooth keeps the grid
    out2 = tmp_path / "json30.glb"
    res = runner.invoke(app, ["animate", str(rigged), str(cap), "-o", str(out2), "--fps", "20",
                              "--smooth", "1"])
    assert res.exit_code == 0, res.output
    _, t2, outputs2 = _animation(out2)
    np.testing.assert_allclose(t2, np.arange(11) / 20, atol=1e-6)
    w2 = outputs2["weights"].reshape(len(t2), -1)[:, ICT_NAMES.index("mouthSmile_L")]
    np.testing.assert_allclose(w2, np.interp(np.arange(11) / 20, times, [.1, .2, .3, .4]),
                               atol=0.03)  # a linear ramp stays near-linear under the filter


def test_frames_json_and_weights_csv(tmp_path: Path) -> None:
    p = tmp_path / "f.json"
    p.write_text(json.dumps({"fps": 10, "frames": [{"JawOpen": 0.1}, {"JawOpen": 0.3},
                                                   {"eyeBlinkLeft": 1}]}))
    cap = read_capture(p)
    np.testing.assert_allclose(cap.times, [0, 0.1, 0.2])
    np.testing.assert_allclose(cap.weights[:, ICT_NAMES.index("jawOpen")], [0.1, 0.3, 0])
    assert cap.weights[2, ICT_NAMES.index("eyeBlink_L")] == 1
    p.write_text(json.dumps({"fps": 10, "frames": [{"JawOpen": 0.1}, {"jawOpen": 0.3}]}))
    with pytest.raises(InputError, match="'JawOpen' and 'jawOpen' both drive jawOpen"):
        read_capture(p)
    c = tmp_path / "w.csv"
    c.write_text("time,jawOpen,cheekPuff,TongueOut\n0,0.5,0.2,1\n0.04,0.6,0.1,0\n")
    cap = read_capture(c)
    np.testing.assert_allclose(cap.weights[:, ICT_NAMES.index("cheekPuff_R")], [0.2, 0.1])
    assert cap.ignored == ["TongueOut"]


@pytest.mark.parametrize("row, message", [
    ("14:22:05:52.000,61" + ",0.1" * 61, "line 4: 63 fields, the header has 63"),
    ("14:22:05:52.000,61" + ",0.1" * 60, "line 4: 62 fields"),
    ("14:22:05:52.000,61,abc" + ",0.1" * 60, "line 4: column 'EyeBlinkLeft' is not a number"),
    ("14:22:05:52.000,61,nan" + ",0.1" * 60, "line 4: column 'EyeBlinkLeft' is 'nan'"),
    ("14:22:xx:52.000,61" + ",0.1" * 61, "line 4: bad Timecode"),
    ("14:22:05:50.000,61" + ",0.1" * 61, "line 4: time"),
])
def test_malformed_live_link_row(tmp_path: Path, row: str, message: str) -> None:
    p = tmp_path / "take.csv"
    live_link_csv(p, frames=2)
    lines = p.read_text().splitlines()
    p.write_text("\n".join(lines + [row]) + "\n")
    if message.startswith("line 4: 63 fields"):  # a well-formed row: parses fine
        assert read_capture(p).num_frames == 3
        return
    with pytest.raises(InputError, match=message.replace("(", r"\(")):
        read_capture(p)
    res = runner.invoke(app, ["animate", str(p), str(p), "-o", str(tmp_path / "x.glb")])
    assert res.exit_code != 0


def test_malformed_inputs_name_the_problem(tmp_path: Path, rigged: Path) -> None:
    p = tmp_path / "bad.csv"
    p.write_text("time,jawOpenn\n0,1\n")
    with pytest.raises(InputError, match="line 1: unknown column.*jawOpenn"):
        read_capture(p)
    p.write_text("time,jawOpen\n0,1\n0.1\n")
    with pytest.raises(InputError, match="line 3: 1 fields"):
        read_capture(p)
    j = tmp_path / "bad.json"
    j.write_text('{"times": [0, 1],\n "weights": {"jawOpen": [0, "x"]}}')
    with pytest.raises(InputError, match=r"weights\['jawOpen'\]\[1\]"):
        read_capture(j)
    j.write_text('{"times": [0, 1],\n "weights": {"jawOpen": [0, 1}}')
    with pytest.raises(InputError, match="line 2: invalid JSON"):
        read_capture(j)
    out = tmp_path / "o.glb"
    out.write_bytes(b"x")
    res = runner.invoke(app, ["animate", str(rigged), str(p), "-o", str(out)])
    assert res.exit_code != 0


def test_gaze_and_head_conventions() -> None:
    eyes = np.radians([[[10, 0, 0], [10, 0, 0]], [[0, 15, 0], [0, -12.5, 0]]])
    g = dict(zip(GAZE, gaze_weights(eyes).T))
    assert g["eyeLookOut_L"][0] == pytest.approx(10 / 35) and g["eyeLookIn_R"][0] == \
        pytest.approx(10 / 30)
    assert g["eyeLookIn_L"][0] == 0 and g["eyeLookOut_R"][0] == 0
    assert g["eyeLookDown_L"][1] == pytest.approx(0.5) and g["eyeLookUp_R"][1] == \
        pytest.approx(0.5)
    q = head_quaternions(np.array([[np.pi / 2, 0, 0]]))
    # yaw +90 deg turns the face (+Z) toward the subject's left (+X)
    np.testing.assert_allclose(quat_matrices(q)[0] @ [0, 0, 1], [1, 0, 0], atol=1e-12)
    q = head_quaternions(np.array([[0, np.pi / 2, 0]]))
    np.testing.assert_allclose(quat_matrices(q)[0] @ [0, 0, 1], [0, -1, 0], atol=1e-12)
