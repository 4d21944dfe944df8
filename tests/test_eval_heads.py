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
    # zero's blinks leave the whole eye showing; toporig's shut it (measured: 1%)
    assert methods["zero"]["blink_open"] == 1.0 and methods["toporig"]["blink_open"] < 0.05
    # zero never folds or tears; toporig's rig of head.glb tears 3 of 45 (jawOpen, mouthClose
    # and mouthRollUpper at the lip corners; 23 before slivers were tied)
    assert methods["zero"]["folded_torn"] == 0.0 and methods["toporig"]["folded_torn"] < 0.15
    (head,) = doc["heads"]
    assert head["path"].endswith("head.glb") and not head["error"] and not head["failures"]
    assert head["reports"]["zero"]["torn"] == []
    assert "jawOpen" in head["reports"]["toporig"]["torn"]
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


def test_a_method_that_crashes_is_one_line_and_the_heads_go_on(monkeypatch):
    from toporig_cli.eval.baselines import ZeroMethod
    from toporig_cli.eval.heads import evaluate_heads

    class Broken(ZeroMethod):
        name = "broken"

        def predict(self, head, controls):
            raise IndexError("index 2 is out of bounds for axis 0 with size 2")

    monkeypatch.delenv("TOPORIG_DEBUG", raising=False)
    run = evaluate_heads([EXAMPLES / "head.glb", EXAMPLES / "missing.glb"],
                         [Broken(), ZeroMethod()])
    good, missing = run.heads
    assert good.failures == {"broken": "internal error: IndexError: index 2 is out of bounds "
                                       "for axis 0 with size 2"}
    assert set(good.reports) == {"zero"}
    assert missing.error and "\n" not in missing.error and not missing.reports
