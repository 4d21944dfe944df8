"""``toporig rig`` end to end on the example head and a randomly rotated copy.

Weights: the bundled ones when installed, else ``$TOPORIG_TEST_WEIGHTS`` (e.g. a dev checkpoint
``runs/dev/best.safetensors``). Without either, the structural checks run with an untrained
network (its learned part is exactly zero) and the localization checks skip.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

import readback
from toporig_cli.controls import ARKIT_NAMES, ICT_NAMES
from toporig_cli.core.asset import Asset, Primitive
from toporig_cli.export.gltf import write_gltf
from toporig_cli.io import load_asset
from toporig_cli.landmarks.schema import evaluate_anchors
from toporig_cli.model.checkpoint import bundled_weights, load_weights, save_weights
from toporig_cli.model.network import NetworkConfig, TopoRigNet
from toporig_cli.rig.mouth import lower_jaw_rigid_motion
from toporig_cli.landmarks.user_file import anchor_points
from toporig_cli.export.rig_run import write_rig
from toporig_cli.rig.pipeline import RigOptions, rig_asset

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
HEAD = EXAMPLES / "head.glb"


def _weights() -> Path | None:
    if bundled_weights().is_file():
        return bundled_weights()
    env = os.environ.get("TOPORIG_TEST_WEIGHTS")
    return Path(env) if env and Path(env).is_file() else None


WEIGHTS = _weights()
needs_trained = pytest.mark.skipif(
    WEIGHTS is None, reason="localization needs trained weights: the bundled weights are not "
    "installed and TOPORIG_TEST_WEIGHTS is not set")


@pytest.fixture(scope="module")
def weights_file(tmp_path_factory) -> Path:
    if WEIGHTS is not None:
        return WEIGHTS
    path = tmp_path_factory.mktemp("w") / "untrained.safetensors"
    save_weights(path, TopoRigNet(NetworkConfig(width=32, global_width=32, cond_width=32)), {})
    return path


@pytest.fixture(scope="module")
def net(weights_file):
    return load_weights(weights_file)


def _rig(path: Path, out: Path, net, opts: RigOptions):
    asset = load_asset(path)
    result = rig_asset(asset, net[0], opts, meta=net[1])
    written = write_rig(asset, result, out)
    return {"asset": asset, "result": result, "mesh": result.welded, "lm": result.landmarks,
            "out": out,
            "report": written["validator"], "src": path}


@pytest.fixture(scope="module")
def head(net, tmp_path_factory):
    return _rig(HEAD, tmp_path_factory.mktemp("rig") / "head_rigged.glb", net, RigOptions())


@pytest.fixture(scope="module")
def rotated(net, head, tmp_path_factory):
    """A randomly rotated (and shifted) copy of the head, rigged with ARKit names from a plain
    478 x 3 landmarks list (axes estimated from the points) and ``--gaze rigid``."""
    tmp = tmp_path_factory.mktemp("rot")
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    rot = q * np.sign(np.linalg.det(q))
    shift = rng.normal(0, 10, 3)
    src = head["asset"].primitives[0]
    prim = Primitive(positions=src.positions @ rot.T + shift, triangles=src.triangles,
                     uv=src.uv, colors=src.colors, material=None, name="head")
    path = tmp / "rotated.glb"
    write_gltf(Asset(path=tmp / "none.obj", format="obj", primitives=[prim]),
               [np.zeros((0, len(prim.positions), 3))], [], path, normals=False)
    pts = head["lm"].points @ rot.T + shift
    lm_path = tmp / "lm.json"
    lm_path.write_text(json.dumps([None if not np.isfinite(p).all() else p.tolist()
                                   for p in pts]))
    run = _rig(path, tmp / "rotated_rigged.glb", net,
               RigOptions(names="arkit", landmarks_path=lm_path, gaze_mode="rigid"))
    run["rotation"] = rot
    return run


RUNS = ["head", "rotated"]


@pytest.fixture(params=RUNS)
def run(request):
    return request.getfixturevalue(request.param)


# --- structure ---------------------------------------------------------------------------


def test_input_arrays_unchanged(run):
    before, after = readback.load(run["src"]), readback.load(run["out"])
    a, b = readback.primitive(before, 0, 0), readback.primitive(after, 0, 0)
    for key in ("POSITION", "TEXCOORD_0", "indices"):
        assert a[key].dtype == b[key].dtype
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_target_names(head, rotated):
    assert head["result"].names == ICT_NAMES and len(head["result"].names) == 53
    assert rotated["result"].names == ARKIT_NAMES and len(rotated["result"].names) == 52
    assert np.abs(head["result"].deltas).max() > 0


def test_target_names_read_back(run):
    g = readback.load(run["out"])
    names = list(run["result"].names)
    with_targets = [m for m in g.meshes if any(p.targets for p in m.primitives)]
    assert len(with_targets) == 2  # the head and the added parts
    for m in with_targets:
        assert m.extras["targetNames"] == names
        for p in m.primitives:
            assert len(p.targets) == len(names)
        assert len(m.weights) == len(names)
    scene = trimesh.load(run["out"], process=False)
    got = [geo.metadata.get("targetNames") for geo in scene.geometry.values()]
    assert names in got


def test_validator_reports_no_errors(run):
    if run["report"] is None:
        pytest.skip("Khronos glTF validator not installed")
    assert run["report"]["errors"] == 0


def test_coincident_vertices_move_identically(head):
    mesh, res = head["mesh"], head["result"]
    (targets,) = mesh.scatter(res.deltas)
    np.testing.assert_array_equal(targets, res.deltas[:, mesh.corner_maps[0]])


def _eye_parts(run):
    res, mesh = run["result"], run["mesh"]
    eyes = res.info["eyes"]
    assert len(eyes) == 2 and {e["side"] for e in eyes} == {"left", "right"}
    return res, mesh, eyes


def test_gaze_is_rigid_rotation(run):
    res, mesh, eyes = _eye_parts(run)
    arkit = run["result"].names[0] != ICT_NAMES[0]
    gaze = [i for i, n in enumerate(res.names) if n.startswith("eyeLook")]
    assert len(gaze) == 8
    eye_ids = res.eye_vertices
    assert len(eye_ids) > 100  # the example's own eyeballs were found, not inserted
    p = mesh.vertices[eye_ids]
    for e in eyes:
        c, r = np.array(e["center"]), e["radius"]
        mine = np.linalg.norm(p - c, axis=1) < 1.5 * r
        for j in gaze:
            side = "Left" if arkit else "_L"
            d = res.deltas[j, eye_ids][mine]
            moved = np.linalg.norm(p[mine] + d - c, axis=1)
            np.testing.assert_allclose(moved, np.linalg.norm(p[mine] - c, axis=1),
                                       atol=1e-4 * r)
            ours = res.names[j].endswith(side) == (e["side"] == "left")
            assert (np.abs(d).max() > 0.05 * r) == ours, res.names[j]
    # gaze moves the skin only around the eyes (the lids follow), or not at all with
    # --gaze rigid; eyes do not move for anything else
    skin = np.setdiff1d(np.arange(len(mesh.vertices)), eye_ids)
    skin_motion = np.linalg.norm(res.deltas[gaze][:, skin], axis=-1).max(0)
    if res.info["gaze"] == "rigid eyeballs":
        assert skin_motion.max() == 0
    else:
        r = max(e["radius"] for e in eyes)
        near = np.min([np.linalg.norm(mesh.vertices[skin] - e["center"], axis=1)
                       for e in eyes], axis=0) < 3.0 * r
        assert skin_motion.max() > 0.05 * r and skin_motion[~near].max() < 0.02 * r
    blinks = [i for i, n in enumerate(res.names) if n.startswith("eyeBlink")]
    other = [i for i in range(len(res.names)) if i not in gaze + blinks]
    assert np.abs(res.deltas[other][:, eye_ids]).max() == 0
    for j in blinks:  # a blink may draw its own eye back, rigidly, along the eye's axis
        d = res.deltas[j, eye_ids]
        for e in eyes:
            mine = np.linalg.norm(p - np.array(e["center"]), axis=1) < 1.5 * e["radius"]
            ours = res.names[j].endswith(("_L", "Left") if e["side"] == "left"
                                         else ("_R", "Right"))
            shift = d[mine] - d[mine][0]
            assert np.abs(shift).max() < 1e-6 * e["radius"]  # rigid: one translation
            depth = np.linalg.norm(d[mine][0]) / e["radius"]
            assert depth <= 0.4 + 1e-6 and (ours or depth == 0), (res.names[j], e["side"])
            if ours:
                assert abs(depth - e.get("blink_recess", 0.0)) < 1e-4


def test_teeth_are_rigid(run):
    res = run["result"]
    parts = {x.role: x for x in res.extras}
    assert {"teeth_upper", "teeth_lower", "tongue", "mouth_bag"} <= set(parts)
    for x in res.extras:
        assert x.deltas.shape == (len(res.names), len(x.positions), 3)
    assert np.abs(parts["teeth_upper"].deltas).max() == 0
    lower = parts["teeth_lower"]
    q = lower.positions
    size = float(np.ptp(q, axis=0).max())
    for j in range(len(res.names)):
        moved = q + lower.deltas[j]
        r, t = lower_jaw_rigid_motion(q, moved)
        assert np.abs(q @ r.T + t - moved).max() < 1e-5 * size, res.names[j]
    jaw_only = {"jawOpen", "jawForward", "jawLeft", "jawRight"}
    for j, n in enumerate(res.names):
        if n not in jaw_only and n != "tongueOut":
            assert np.abs(lower.deltas[j]).max() == 0, n
    if "tongueOut" in res.names:
        assert np.abs(parts["tongue"].deltas[res.names.index("tongueOut")]).max() > 0


# --- localization (trained weights) ------------------------------------------------------


def _side_pair(lm, a: int, b: int) -> tuple[int, int]:
    """(subject's left, subject's right) of two mirrored MediaPipe landmarks."""
    left_axis = np.cross(lm.up, lm.forward)
    return (a, b) if (lm.points[a] - lm.points[b]) @ left_axis > 0 else (b, a)


def _at(head, name: str, ids, radius: float = 0.6) -> np.ndarray:
    """Largest |delta| of ``name`` on the skin (eyes excluded) within ``radius`` cm-scaled by
    the head (radius x 1/25 of the head height) of each landmark."""
    res, mesh, lm = head["result"], head["mesh"], head["lm"]
    mag = np.linalg.norm(res.target(name), axis=1)
    skin = np.ones(len(mesh.vertices), bool)
    skin[res.eye_vertices] = False
    r = radius * lm.head_height / 25.0
    out = []
    for i in ids:
        near = skin & (np.linalg.norm(mesh.vertices - lm.points[i], axis=1) < r)
        out.append(mag[near].max() if near.any() else 0.0)
    return np.array(out)


@needs_trained
def test_eye_blink_moves_left_upper_lid(head):
    left, right = _side_pair(head["lm"], 159, 386)
    d = _at(head, "eyeBlink_L", [left, right])
    assert d[0] > 3 * d[1] and d[0] > 0
    res, mesh, lm = head["result"], head["mesh"], head["lm"]
    mag = np.linalg.norm(res.target("eyeBlink_L"), axis=1)
    top = mesh.vertices[np.argsort(mag)[-20:]].mean(0)  # where it moves most
    assert np.linalg.norm(top - lm.points[left]) < np.linalg.norm(top - lm.points[right])


@needs_trained
def test_jaw_open_moves_chin_down_not_forehead(head):
    res, mesh, lm = head["result"], head["mesh"], head["lm"]
    d = evaluate_anchors(res.target("jawOpen"), mesh.faces, lm.face[[152, 10]],
                         lm.bary[[152, 10]])
    assert d[0] @ lm.up < 0
    chin, forehead = _at(head, "jawOpen", [152, 10])
    assert chin > 5 * forehead


@needs_trained
def test_brow_inner_up_right_stays_right(head):
    left, right = _side_pair(head["lm"], 107, 336)
    d = _at(head, "browInnerUp_R", [right, left])
    assert d[0] > 1.5 * d[1]


# --- helpers and CLI ---------------------------------------------------------------------


def test_anchor_points_on_surface():
    m = trimesh.creation.icosphere(3)
    rng = np.random.default_rng(0)
    f = rng.integers(len(m.faces), size=50)
    b = rng.dirichlet([1, 1, 1], size=50)
    pts = np.einsum("nk,nkc->nc", b, m.vertices[m.faces[f]])
    pts[3] = np.nan
    face, bary, out = anchor_points(np.asarray(m.vertices), np.asarray(m.faces), pts)
    ok = np.arange(50) != 3
    assert face[3] == -1 and np.isnan(out[3]).all()
    np.testing.assert_allclose(out[ok], pts[ok], atol=1e-9)


def _toporig(*args: str) -> subprocess.CompletedProcess:
    code = "import sys; from toporig_cli.cli.app import main; sys.argv[0] = 'toporig'; main()"
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                          timeout=120)


def test_cli_bad_inputs(tmp_path, weights_file):
    out = tmp_path / "o.glb"
    out.write_bytes(b"x")
    for args in (["rig", str(tmp_path / "missing.obj"), "-o", str(tmp_path / "m.glb")],
                 ["rig", str(HEAD), "-o", str(out), "--weights", str(weights_file)],
                 ["rig", str(HEAD), "-o", str(HEAD), "--force"]):
        p = _toporig(*args)
        assert p.returncode != 0, args
        lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("error:"), p.stderr


def test_cli_rig_with_landmarks_and_preview(tmp_path, head, weights_file):
    from typer.testing import CliRunner

    from toporig_cli.cli.app import app

    lm_path = tmp_path / "lm.json"
    lm_path.write_text(json.dumps(head["lm"].to_json()))
    out, png = tmp_path / "cli.glb", tmp_path / "cli.png"
    res = CliRunner().invoke(app, ["rig", str(EXAMPLES / "head.obj"), "-o", str(out),
                                   "--weights", str(weights_file), "--landmarks", str(lm_path),
                                   "--controls", "jawOpen,eyeLookUp_L", "--preview", str(png)])
    assert res.exit_code == 0, res.output
    g = readback.load(out)
    assert g.meshes[0].extras["targetNames"] == ["eyeLookUp_L", "jawOpen"]
    assert png.stat().st_size > 1000
    src = load_asset(EXAMPLES / "head.obj").primitives[0]
    back = readback.primitive(g, 0, 0)
    np.testing.assert_array_equal(back["POSITION"], src.positions.astype(np.float32))
    np.testing.assert_array_equal(back["indices"], src.triangles)


def test_cli_batch_goes_on_after_a_failure(tmp_path, weights_file):
    from typer.testing import CliRunner

    from toporig_cli.cli.app import app

    res = CliRunner().invoke(app, ["rig", str(tmp_path / "missing.obj"),
                                   str(EXAMPLES / "head.ply"), "--out-dir", str(tmp_path / "o"),
                                   "--weights", str(weights_file), "--controls", "jawOpen",
                                   "--no-gaze"])
    assert res.exit_code == 1, res.output
    assert (tmp_path / "o" / "head_rigged.glb").is_file()
    assert "failed" in res.output and "ok" in res.output


def test_split_decoder_matches_network():
    import torch

    from toporig_cli.model.inputs import mesh_inputs
    from toporig_cli.rig.predict import predict_displacements

    torch.manual_seed(0)
    m = trimesh.creation.icosphere(3)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    net = TopoRigNet(NetworkConfig(width=32, global_width=16, cond_width=24)).eval()
    torch.nn.init.normal_(net.displacement[-1].weight, std=0.5)
    inp = mesh_inputs(v, f, None)
    ctl = ("jawOpen", "eyeBlink_L", "mouthSmile_R")
    slow = predict_displacements(net, v, f, None, (0, 1, 0), (0, 0, 1), ctl, inputs=inp,
                                 fast=False)
    fast = predict_displacements(net, v, f, None, (0, 1, 0), (0, 0, 1), ctl, inputs=inp,
                                 chunk_vertices=2)
    assert np.abs(slow).max() > 0
    np.testing.assert_allclose(fast, slow, atol=1e-5 * np.abs(slow).max())


def test_existing_mouth_is_kept_rigid_or_replaced(head, net):
    """A head that already has an inner mouth (ours, written into the input as separate
    primitives): it is detected and jaw-coupled, or ``replace_mouth`` adds ours as well."""
    parts = [x for x in head["result"].extras if x.role in
             ("mouth_bag", "gums_upper", "teeth_upper", "gums_lower", "teeth_lower", "tongue")]
    prims = list(head["asset"].primitives) + [x.to_primitive() for x in parts]
    asset = Asset(path=head["asset"].path, format="glb", primitives=prims)
    opts = RigOptions(controls=("jawOpen", "mouthSmile_L"), gaze=False)
    res = rig_asset(asset, net[0], opts, meta=net[1], landmarks=head["lm"])
    assert res.info["mouth"] == "kept", res.info
    found = res.info["oral_parts"]
    assert found["upper_teeth"] > 0 and found["lower_teeth"] > 0
    assert not any(x.role.startswith("teeth") for x in res.extras)
    mesh = res.welded
    offsets = np.cumsum([0] + [len(p.positions) for p in prims])
    roles = [x.role for x in parts]
    lower = mesh.corner_maps[len(head["asset"].primitives) + roles.index("teeth_lower")]
    upper = mesh.corner_maps[len(head["asset"].primitives) + roles.index("teeth_upper")]
    assert offsets[-1] == asset.num_vertices
    q = mesh.vertices[lower]
    for j in range(len(res.names)):
        moved = q + res.deltas[j, lower]
        r, t = lower_jaw_rigid_motion(q, moved)
        assert np.abs(q @ r.T + t - moved).max() < 1e-5 * float(np.ptp(q, axis=0).max())
    assert np.abs(res.deltas[:, upper]).max() == 0
    assert np.abs(res.deltas[res.names.index("mouthSmile_L"), lower]).max() == 0
    replaced = rig_asset(asset, net[0], RigOptions(controls=("jawOpen",), gaze=False,
                                                    replace_mouth=True),
                         meta=net[1], landmarks=head["lm"])
    assert replaced.info["mouth"].startswith("inserted")
    assert any(x.role == "teeth_lower" for x in replaced.extras)


def test_missing_eyes_get_inserted_eyeballs(head, net):
    """The head without its eyeballs (landmarks reused; those that sat on the eyes dropped):
    an eyeball is inserted behind each opening, rotates rigidly for gaze, and stays still
    for the other controls."""
    from dataclasses import replace

    src, mesh, lm = head["asset"].primitives[0], head["mesh"], head["lm"]
    eyes = np.zeros(len(src.positions), bool)
    eyes[np.isin(mesh.corner_maps[0], head["result"].eye_vertices)] = True
    assert eyes.any() and not eyes[: np.argmax(eyes)].any()  # eyes come after the skin
    keep_f = ~eyes[src.triangles].any(1)
    n = int(np.argmax(eyes))
    prim = Primitive(positions=src.positions[:n], triangles=src.triangles[keep_f],
                     uv=src.uv[:n], colors=src.colors[:n], name="skin")
    asset = Asset(path=head["asset"].path, format="glb", primitives=[prim])
    n_faces = int(keep_f.sum())
    gone = lm.face >= n_faces
    lm2 = replace(lm, face=np.where(gone, -1, lm.face), points=np.where(gone[:, None], np.nan,
                                                                         lm.points))
    res = rig_asset(asset, net[0], RigOptions(controls=("eyeLookUp_L", "eyeLookIn_R",
                                                        "jawOpen", "eyeBlink_L")),
                    meta=net[1], landmarks=lm2)
    assert [e["inserted"] for e in res.info["eyes"]] == [True, True]
    balls = [x for x in res.extras if x.role == "eyeball"]
    assert sorted(x.side for x in balls) == ["left", "right"]
    assert len(res.eye_vertices) == 0
    for x in balls:
        e = next(e for e in res.info["eyes"] if e["side"] == x.side)
        c, r = np.array(e["center"]), e["radius"]
        for j, name in enumerate(res.names):
            d = x.deltas[j]
            if name == "eyeBlink_L":  # at most drawn back, rigidly, by its blink's recess
                recess = e.get("blink_recess", 0.0) if x.side == "left" else 0.0
                np.testing.assert_allclose(d, np.broadcast_to(d[0], d.shape), atol=1e-6 * r)
                assert np.linalg.norm(d[0]) == pytest.approx(recess * r, abs=1e-4 * r)
                continue
            np.testing.assert_allclose(np.linalg.norm(x.positions + d - c, axis=1),
                                       np.linalg.norm(x.positions - c, axis=1), atol=1e-4 * r)
            ours = name.startswith("eyeLook") and name.endswith("_L" if x.side == "left"
                                                                 else "_R")
            assert (np.abs(d).max() > 0.05 * r) == ours, (x.side, name)


def test_zero_residual_weights_load_without_torch(tmp_path):
    """``load_rigger`` tells a corrective network whose residual head is zero from its file
    alone (``PriorOnly``: the rig it gives is the prior's, as the network's would be); a trained
    residual, the paper's network and unreadable files go to ``load_weights``."""
    import torch

    from toporig_cli.errors import WeightsError
    from toporig_cli.model.bundled import PriorOnly, load_rigger

    cfg = NetworkConfig(width=16, global_width=16, cond_width=16, prior_dim=7)
    zero = TopoRigNet(cfg)
    save_weights(tmp_path / "zero.safetensors", zero, {})
    rigger, meta = load_rigger(tmp_path / "zero.safetensors")
    assert isinstance(rigger, PriorOnly) and rigger.residual_is_zero() and rigger.corrective
    assert meta["config"]["prior_dim"] == 7
    trained = TopoRigNet(cfg)
    with torch.no_grad():
        trained.displacement[-1].bias[1] = 1e-3
    save_weights(tmp_path / "trained.safetensors", trained, {})
    net, _ = load_rigger(tmp_path / "trained.safetensors")
    assert isinstance(net, TopoRigNet) and not net.residual_is_zero()
    paper = TopoRigNet(NetworkConfig(width=16, global_width=16, cond_width=16))
    save_weights(tmp_path / "paper.safetensors", paper, {})
    assert isinstance(load_rigger(tmp_path / "paper.safetensors")[0], TopoRigNet)
    (tmp_path / "broken.safetensors").write_bytes(b"not weights")
    (tmp_path / "broken.json").write_text((tmp_path / "zero.json").read_text())
    with pytest.raises(WeightsError):
        load_rigger(tmp_path / "broken.safetensors")


@pytest.mark.skipif(not bundled_weights().is_file(), reason="the bundled weights are not "
                    "installed")
def test_cli_rig_never_imports_torch_with_the_bundled_weights(tmp_path):
    """The bundled residual is zero, so ``toporig rig`` runs the prior without importing torch
    (about 2 s of every run a batch script starts) and writes the same rig."""
    code = ("import runpy, sys\n"
            f"sys.argv = ['toporig', 'rig', {str(HEAD)!r}, '-o', {str(tmp_path / 'r.glb')!r}]\n"
            "try:\n    runpy.run_module('toporig_cli', run_name='__main__')\n"
            "except SystemExit as exc:\n    assert not exc.code, exc.code\n"
            "assert 'torch' not in sys.modules, 'torch was imported'\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (tmp_path / "r.glb").is_file()
