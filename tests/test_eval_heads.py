"""``toporig eval --heads``: the perceptual check score per method on an unrigged head (shipped
weights, real renderer and classifier; no mocks)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from toporig_cli.cli.app import app
from toporig_cli.controls import LEARNED
from toporig_cli.errors import InputError

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.fixture(scope="module")
def scored(tmp_path_factory) -> tuple[dict, Path, str]:
    """``toporig eval --heads examples/head.glb --methods toporig,zero``: heads.json, the out
    folder and the printed output."""
    out = tmp_path_factory.mktemp("eval_heads")
    res = CliRunner().invoke(app, ["eval", "--heads", str(EXAMPLES / "head.glb"),
                                   "--methods", "toporig,zero", "--out", str(out)])
    assert res.exit_code == 0, res.output
    return json.loads((out / "heads.json").read_text()), out, res.output


def test_scores_per_method(scored):
    doc, out, output = scored
    methods = doc["methods"]
    assert set(methods) == {"toporig", "zero"}
    assert methods["zero"]["score"] == 0.0  # every target dead
    assert methods["toporig"]["score"] > methods["zero"]["score"]
    assert methods["toporig"]["seconds_per_head"] > 0
    assert methods["toporig"]["checkable"] == methods["zero"]["checkable"] > 0
    (head,) = doc["heads"]
    assert head["path"].endswith("head.glb") and not head["error"] and not head["failures"]
    zero = head["reports"]["zero"]
    assert [r["control"] for r in zero["rows"]] == list(LEARNED)
    assert {r["status"] for r in zero["rows"]} == {"dead", "not checkable"}
    assert "| toporig |" in (out / "heads.md").read_text()
    assert "toporig" in output and "head.glb" in output


def test_one_mode_only(tmp_path):
    res = CliRunner().invoke(app, ["eval", "--data", str(tmp_path), "--heads",
                                   str(EXAMPLES / "head.glb")])
    assert isinstance(res.exception, InputError)
    message = str(res.exception)
    assert "exactly one of --data" in message and "--heads" in message
    assert "\n" not in message
    res = CliRunner().invoke(app, ["eval"])
    assert isinstance(res.exception, InputError)
