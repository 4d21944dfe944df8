"""``toporig check``: the perceptual self-check on the shipped model's rig of the example head,
and on deliberately broken copies of it (real rig, renderer and classifier; no mocks)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from toporig_cli.cli.app import app
from toporig_cli.controls import ICT_NAMES
from toporig_cli.errors import InputError

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.fixture(scope="module")
def rigged(tmp_path_factory) -> Path:
    """``toporig rig examples/head.glb`` with the shipped weights, once per module."""
    out = tmp_path_factory.mktemp("check") / "rigged.glb"
    res = CliRunner().invoke(app, ["rig", str(EXAMPLES / "head.glb"), "-o", str(out)])
    assert res.exit_code == 0, res.output
    return out


@pytest.fixture(scope="module")
def checked(rigged, tmp_path_factory) -> tuple[dict, Path]:
    """``toporig check RIGGED --json --out DIR``: the printed report and DIR."""
    out = tmp_path_factory.mktemp("check_out")
    res = CliRunner().invoke(app, ["check", str(rigged), "--json", "--out", str(out)])
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout), out


def test_report_covers_every_target(checked):
    report, out = checked
    rows = {r["control"]: r for r in report["rows"]}
    assert list(rows) == list(ICT_NAMES)  # one row per target, 53 for the default rig
    assert 0.0 <= report["score"] <= 1.0
    assert report["checkable"] + len(report["not_checkable"]) == len(ICT_NAMES)
    assert report["passed"] == sum(r["status"] == "pass" for r in report["rows"])
    assert {"cheekPuff_L", "cheekPuff_R"} <= set(report["not_checkable"])
    jaw = rows["jawOpen"]
    assert jaw["status"] == "pass" and jaw["rank"] <= 3 and jaw["rise"] > 0.1
    assert all(r["top"] is None or len(r["top"]) == 3 for r in report["rows"])
    assert json.loads((out / "check.json").read_text()) == report
    assert "| jawOpen | jawOpen |" in (out / "check.md").read_text()
    # the shipped blinks shut their eyes (measured: 1% and 2% of each eye left showing)
    assert set(report["blinks_open"]) == {"eyeBlink_L", "eyeBlink_R"}
    assert max(report["blinks_open"].values()) < 0.05
    assert "eye left showing at full blink" in (out / "check.md").read_text()
    # folding or tearing: jawOpen and mouthClose stretch the lip corners (ICT's own targets
    # do too); 23 of the 45 learned targets tore before sliver edges were tied (rig.slivers)
    assert "jawOpen" in report["torn"] and len(report["torn"]) <= 6
    assert "fold or tear: jawOpen" in (out / "check.md").read_text()
    assert (out / "check.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_broken_rig_is_flagged(rigged):
    """Left/right targets exchanged are swaps; a zeroed target is dead."""
    from toporig_cli.eval.check import check_rig, load_rig

    rig = load_rig(rigged)
    idx = {n: i for i, n in enumerate(rig.names)}
    broken = rig.deltas.copy()
    for a, b in (("eyeLookOut_L", "eyeLookOut_R"), ("eyeBlink_L", "eyeBlink_R")):
        broken[[idx[a], idx[b]]] = rig.deltas[[idx[b], idx[a]]]
    broken[idx["jawOpen"]] = 0.0
    rig.deltas = broken
    report = check_rig(rig, ["eyeLookOut_L", "eyeLookOut_R", "eyeBlink_L", "eyeBlink_R",
                             "jawOpen"])
    status = {r.control: r.status for r in report.rows}
    assert status["eyeLookOut_L"] == status["eyeLookOut_R"] == "swap"
    # exchanged blinks never pass (swap, or miss/dead while the shipped blinks close weakly)
    assert status["eyeBlink_L"] != "pass" and status["eyeBlink_R"] != "pass"
    assert status["jawOpen"] == "dead"
    assert report.score == 0.0 and np.isfinite(report.score)
    # a blink moved to the other eye leaves its own eye wide open
    assert min(report.blinks_open.values()) > 0.9


def test_bad_input_is_an_input_error(tmp_path, checked, rigged):
    res = CliRunner().invoke(app, ["check", str(EXAMPLES / "head.glb")])
    assert isinstance(res.exception, InputError) and "morph targets" in str(res.exception)
    res = CliRunner().invoke(app, ["check", str(rigged), "--out", str(checked[1])])
    assert isinstance(res.exception, InputError) and "--force" in str(res.exception)
    (tmp_path / "file").write_text("x")
    res = CliRunner().invoke(app, ["check", str(EXAMPLES / "head.glb"), "--out",
                                   str(tmp_path / "file")])
    assert res.exit_code != 0


def test_mouth_close_is_shown_over_the_open_jaw(rigged):
    """mouthClose, defined over jawOpen (``controls.POSED_OVER``), is labelled and shown posed
    over it: its cell is the render of jawOpen + mouthClose, not of mouthClose alone (which
    drives the lower lip up into the upper one)."""
    from toporig_cli.controls import rest_pose
    from toporig_cli.eval.check import load_rig
    from toporig_cli.rig.preview import contact_sheet, posed_targets

    rig = load_rig(rigged)
    idx = {n: i for i, n in enumerate(rig.names)}
    jaw, close = rig.deltas[idx["jawOpen"]], rig.deltas[idx["mouthClose"]]
    labels, rests = posed_targets(rig.names, rig.deltas, [idx["mouthClose"], idx["browDown_L"]])
    assert labels == ["mouthClose + jawOpen", "browDown_L"] and rests[1] is None
    np.testing.assert_array_equal(rests[0], jaw)
    assert rest_pose("mouthClose", ["mouthClose"], close[None]) is None  # no base: as it is
    lm = rig.landmarks

    def sheet(deltas, rest=None):
        return contact_sheet(rig.vertices, rig.faces, deltas[None], labels[:1], lm.up,
                             lm.forward, focus=lm.points[lm.valid],
                             rests=None if rest is None else [rest]).astype(float)

    posed, summed, alone = sheet(close, jaw), sheet(jaw + close), sheet(close)
    assert np.abs(posed - summed).mean() < 0.1
    assert np.abs(posed - alone).mean() > 1.0
