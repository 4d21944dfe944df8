"""``toporig eval``: protocol numbers, zero baseline, written reports, reference rigs."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

from synthetic_data import write_synthetic_dataset
from toporig_cli.cli.app import app
from toporig_cli.core.asset import Asset, Primitive
from toporig_cli.data.dataset import DataDir
from toporig_cli.eval.baselines import Head, ZeroMethod, parse_methods
from toporig_cli.eval.metrics import PairError, best_gain, pair_error, summarize
from toporig_cli.eval.protocol import MASK_KEYS, evaluate_data, summary
from toporig_cli.eval.reference import compare_targets, load_reference, map_target_name
from toporig_cli.export.gltf import write_gltf
from toporig_cli.model.checkpoint import save_weights
from toporig_cli.model.network import NetworkConfig, TopoRigNet


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> tuple[Path, Path]:
    """A 4-identity synthetic data set and an untrained 8-wide network."""
    root = tmp_path_factory.mktemp("eval")
    data = write_synthetic_dataset(root / "data", identities=4)
    net = TopoRigNet(NetworkConfig(width=8, global_width=8, cond_width=8))
    weights = root / "tiny.safetensors"
    save_weights(weights, net, {"train_config": {"landmarks": True, "fourier": True}})
    return data, weights


def test_pair_error_hand_computed():
    # scale 2 mm per unit. Reference lengths (mm): 0.004 (out of both masks), 0.5 (in the
    # 0.01 mm mask only), 2 and 4 (both masks).
    ref = np.array([[0.002, 0, 0], [0.25, 0, 0], [0, 1.0, 0], [0, 0, 2.0]])
    err = np.array([[9.0, 9, 9], [0.1, 0, 0], [0, 0.3, 0.4], [0.2, 0.2, 0.1]])  # units
    pred = ref + err
    e = pair_error(pred, ref, 2.0, 0.01)
    # masked vertices 1..3, error in mm = 2 * err; MAE over 9 coordinates
    assert e.count == 3
    assert e.mae == pytest.approx(2 * (0.1 + 0.3 + 0.4 + 0.2 + 0.2 + 0.1) / 9)
    norms = sorted([0.2, 1.0, 0.6])  # 2 * |err| per vertex: 0.2, 1.0, 0.6
    assert e.q95 == pytest.approx(norms[1] + 0.9 * (norms[2] - norms[1]))  # linear, pos 1.9
    m = pair_error(pred, ref, 2.0, 1.0)
    assert m.count == 2
    assert m.mae == pytest.approx(2 * (0.3 + 0.4 + 0.2 + 0.2 + 0.1) / 6)
    assert m.q95 == pytest.approx(0.6 + 0.95 * (1.0 - 0.6))  # 2 values: pos 0.95
    # equal weight per pair, not per vertex; empty masks are skipped
    s = summarize([PairError(1.0, 2.0, 1), PairError(3.0, 4.0, 1000),
                   PairError(float("nan"), float("nan"), 0)])
    assert (s["mae_mm"], s["q95_mm"], s["pairs"]) == (2.0, 3.0, 2)


def test_best_gain():
    ref = np.random.default_rng(0).normal(size=(50, 3))
    assert best_gain(0.5 * ref, ref) == pytest.approx(2.0)
    assert best_gain(np.zeros_like(ref), ref) == 0.0


def test_parse_methods_always_adds_zero():
    assert parse_methods("toporig") == ("toporig", "zero")
    with pytest.raises(Exception, match="unknown method"):
        parse_methods("toporig,magic")


def test_zero_fraction_is_one(tiny):
    data, _ = tiny
    run = evaluate_data(DataDir(data), [ZeroMethod()], "test", map_samples=0)
    summ = summary(run)
    for stream in ("ict", "transfer", "all"):
        for mk in MASK_KEYS:
            z = summ["methods"]["zero"][stream][mk]
            assert z["pairs"] > 0
            assert z["mae_frac"] == pytest.approx(1.0) and z["q95_frac"] == pytest.approx(1.0)
    assert summ["methods"]["zero"]["all"][MASK_KEYS[0]]["pairs"] == 2 * 45


class _Broken(ZeroMethod):
    """A method with a bug: every prediction raises."""

    name = "broken"

    def predict(self, head: Head, controls: tuple[str, ...]) -> np.ndarray:
        raise ValueError("index 2 is out of bounds")


def test_a_method_that_crashes_is_recorded_and_the_run_goes_on(tiny, monkeypatch):
    data, _ = tiny
    monkeypatch.delenv("TOPORIG_DEBUG", raising=False)
    run = evaluate_data(DataDir(data), [_Broken(), ZeroMethod()], "test", map_samples=0)
    assert run.failures and all(m == "broken" and msg == "internal error: ValueError: index 2 "
                                "is out of bounds" for m, _, msg in run.failures)
    assert {r.method for r in run.records} == {"zero"}
    monkeypatch.setenv("TOPORIG_DEBUG", "1")
    with pytest.raises(ValueError):
        evaluate_data(DataDir(data), [_Broken()], "test", map_samples=0)


def test_eval_cli_writes_reports(tiny, tmp_path):
    data, weights = tiny
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["eval", "--data", str(data), "--weights", str(weights),
                                   "--methods", "toporig,zero", "--out", str(out),
                                   "--maps", "1"])
    assert res.exit_code == 0, res.output
    doc = json.loads((out / "results.json").read_text())
    assert set(doc["methods"]) == {"toporig", "zero"}
    assert "240 mm" in doc["protocol"] and "up axis" in doc["protocol"]
    assert doc["seconds_per_head"]["toporig"]["all"] > 0
    md = (out / "results.md").read_text()
    assert "| toporig | ict |" in md and "| zero | transfer |" in md
    rows = list(csv.DictReader((out / "per_control.csv").open()))
    assert {r["method"] for r in rows} == {"toporig", "zero"}
    assert {"jawOpen", "eyeBlink_L"} <= {r["control"] for r in rows}
    pngs = list((out / "maps").glob("*.png"))
    assert len(pngs) == 1 and pngs[0].read_bytes()[:4] == b"\x89PNG"
    assert "zero" in res.output and "MAE/0" in res.output


def _sphere_reference(tmp_path: Path) -> tuple[Path, np.ndarray]:
    s = trimesh.creation.icosphere(3)
    v = s.vertices * 10.0
    asset = Asset(path=tmp_path / "sphere.obj", format="obj",
                  primitives=[Primitive(positions=v, triangles=s.faces.astype(np.int64))])
    rng = np.random.default_rng(1)
    d = rng.normal(size=(3, len(v), 3)) * 0.1
    out = tmp_path / "ref.glb"
    write_gltf(asset, [d], ["jawOpen", "eyeBlinkLeft", "unknownShape"], out, normals=False)
    return out, d


def test_reference_mapping_and_self_score(tmp_path):
    path, d = _sphere_reference(tmp_path)
    rig = load_reference(path)
    assert rig.names == ("jawOpen", "eyeBlinkLeft")
    assert rig.sources == (("jawOpen",), ("eyeBlink_L",))
    assert [n for n, _ in rig.unknown] == ["unknownShape"]
    assert np.allclose(rig.deltas[0], d[0], atol=1e-6)  # one welded vertex per sphere vertex
    rows = compare_targets(rig.deltas, rig, 2.0)  # the reference scored against itself
    assert all(r["mae_0.01mm"] == 0 and r["q95_0.01mm"] == 0 for r in rows)
    assert rows[0]["gain"] == pytest.approx(1.0)
    assert map_target_name("browInnerUp")[0] == ("browInnerUp_L", "browInnerUp_R")
    assert map_target_name("eyeLookUpLeft")[1].startswith("gaze")
    assert map_target_name("tongueOut")[0] == ()


def test_eval_cli_reference(tmp_path):
    path, _ = _sphere_reference(tmp_path)
    out = tmp_path / "rout"
    res = CliRunner().invoke(app, ["eval", "--reference", str(path), "--methods", "zero",
                                   "--no-semantic", "--out", str(out)])
    assert res.exit_code == 0, res.output
    doc = json.loads((out / "reference.json").read_text())
    ref = doc["references"][0]
    assert [u["name"] for u in ref["unknown"]] == ["unknownShape"]
    targets = [r["target"] for r in ref["per_method"]["zero"]]
    assert targets == ["jawOpen", "eyeBlinkLeft", "mean"]
    assert ref["per_method"]["zero"][0]["gain"] == 0.0
    assert "unknownShape" in (out / "reference.md").read_text()
    assert list((out / "maps").glob("*.png"))


def test_rbf_on_ict_template_is_near_exact(ict_dir):
    """On the ICT neutral itself (landmarks = the template's) the warp is ~identity, so the RBF
    baseline returns ICT's own deltas."""
    from toporig_cli.prior.fit import FIT_REGION
    from toporig_cli.data.ict import load_ict
    from toporig_cli.eval.baselines import rbf_method

    ict = load_ict(ict_dir)
    m = rbf_method(ict)
    hi = FIT_REGION[1]
    tris = ict.triangles[(ict.triangles <= hi).all(1)]
    head = Head(ict.neutral[: hi + 1] * 0.01, tris, m.template.landmarks[:, :] * 0.01,
                np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0]))
    pred = m.predict(head, ("jawOpen", "mouthSmile_L"))
    ref = np.stack([ict.expression(n)[: hi + 1] for n in ("jawOpen", "mouthSmile_L")]) * 0.01
    scale = 240.0 / np.ptp(head.vertices[:, 1])
    for k in range(2):
        e, z = pair_error(pred[k], ref[k], scale), pair_error(0 * ref[k], ref[k], scale)
        assert e.mae < 0.1 * z.mae


def test_reference_on_ict_head(ict_dir, tmp_path):
    """An ICT head with two ARKit-named targets: the reference scores 0 against itself, RBF
    beats zero, and the classifier's jawOpen score rises on the rendered jawOpen target."""
    from toporig_cli.prior.fit import FIT_REGION
    from toporig_cli.data.ict import load_ict
    from toporig_cli.eval.baselines import rbf_method
    from toporig_cli.eval.reference import evaluate_reference

    ict = load_ict(ict_dir)
    keep = np.zeros(ict.num_vertices, bool)
    keep[: FIT_REGION[1] + 1] = True
    lo, hi = ict.ranges["eyeballs"]
    keep[lo:hi + 1] = True  # the detector needs eyes
    ids = np.flatnonzero(keep)
    remap = np.cumsum(keep) - 1
    tris = remap[ict.triangles[keep[ict.triangles].all(1)]]
    asset = Asset(path=tmp_path / "ict.obj", format="obj",
                  primitives=[Primitive(positions=ict.neutral[ids], triangles=tris)])
    d = np.stack([ict.expression(n)[ids] for n in ("jawOpen", "eyeBlink_L")])
    path = tmp_path / "ict_ref.glb"
    write_gltf(asset, [d], ["jawOpen", "eyeBlinkLeft"], path, normals=False)
    rig = load_reference(path)
    assert all(r["mae_0.01mm"] == 0 for r in compare_targets(rig.deltas, rig, 1.0))
    res = evaluate_reference(rig, [rbf_method(ict), ZeroMethod()], semantic=True,
                             up=np.array([0.0, 1.0, 0.0]), forward=np.array([0.0, 0.0, 1.0]))
    assert not res.failures, res.failures
    rbf, zero = res.per_method["rbf"][-1], res.per_method["zero"][-1]
    assert rbf["target"] == "mean" and rbf["mae_0.01mm"] < 0.5 * zero["mae_0.01mm"]
    jaw = next(r for r in res.semantic["reference"]["rows"] if r["target"] == "jawOpen")
    assert jaw["rise"] > 0.1 and jaw["top3"]


def test_toporig_method_with_the_bundled_weights_needs_no_torch():
    """The bundled residual is zero: eval's ``toporig`` runs the prior as ``rig`` does
    (``model.bundled.PriorOnly``), and only ``toporig-paper`` loads a network."""
    import subprocess
    import sys

    code = ("import sys\n"
            "from toporig_cli.eval.baselines import make_methods\n"
            "(m, _) = make_methods(('toporig', 'zero'))\n"
            "assert type(m.net).__name__ == 'PriorOnly', type(m.net)\n"
            "assert 'torch' not in sys.modules, 'torch was imported'\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
