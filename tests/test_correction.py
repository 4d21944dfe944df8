"""The prior's trained template-space correction (``model.correction``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from synthetic_data import write_synthetic_dataset
from toporig_cli.controls import LEARNED
from toporig_cli.errors import InputError, WeightsError
from toporig_cli.model.correction import (CorrectionFit, TemplateCorrection, corrected_deltas,
                                          load_correction)
from toporig_cli.prior.align import Similarity
from toporig_cli.prior.expressions import Prior
from toporig_cli.prior.template import LASHES, bundled_template, bundled_template_path

CONTROLS = ("jawOpen", "eyeBlink_L")
EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "head.glb"


def _tilted() -> Similarity:
    c, s = np.cos(0.4), np.sin(0.4)
    rot = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return Similarity(2.0, rot, np.array([1.0, -2.0, 0.5]))


def _prior_on_vertices(template_faces: np.ndarray, vertex_ids: np.ndarray,
                       to_template: Similarity, deltas: np.ndarray) -> Prior:
    """A prior whose head vertices each matched one template vertex exactly."""
    face = np.array([np.flatnonzero((template_faces == i).any(1))[0] for i in vertex_ids])
    bary = (template_faces[face] == vertex_ids[:, None]).astype(np.float64)
    return Prior(deltas=deltas.astype(np.float32), controls=CONTROLS,
                 confidence=np.zeros((len(vertex_ids), 4), np.float32), face=face, bary=bary,
                 to_template=to_template)


def test_fit_learns_the_repeated_error_and_adds_it_back() -> None:
    """Two heads in a tilted, scaled frame share one template-space error and differ by noise
    of opposite sign: the fit recovers the shared part, and ``term`` carries it back into each
    head's frame."""
    rng = np.random.default_rng(0)
    faces = np.array([[0, 1, 2], [1, 3, 2], [2, 3, 4]])
    shared = rng.normal(size=(2, 5, 3))
    noise = rng.normal(size=(2, 5, 3))
    ids = np.arange(5)
    sim = _tilted()
    fit = CorrectionFit(CONTROLS, 5)
    priors = []
    for sign in (1.0, -1.0):
        prior = _prior_on_vertices(faces, ids, sim, rng.normal(size=(2, 5, 3)))
        reference = prior.deltas + sim.inverse().apply_vectors(shared + sign * noise)
        fit.add(prior, faces, reference, np.ones(2, bool))
        priors.append((prior, reference))
    corr = fit.finish(shrink=0.0)
    np.testing.assert_allclose(corr.deltas, shared, atol=1e-5)
    prior, reference = priors[0]
    fixed = prior.deltas + corr.term(prior, faces)
    np.testing.assert_allclose(fixed - reference, -sim.inverse().apply_vectors(noise), atol=1e-4)
    assert corr.meta["samples"] == 2


def test_shrink_pulls_rarely_seen_points_to_zero() -> None:
    faces = np.array([[0, 1, 2]])
    ids = np.array([0, 1, 2])
    fit = CorrectionFit(CONTROLS, 3)
    prior = _prior_on_vertices(faces, ids, _tilted(), np.zeros((2, 3, 3)))
    fit.add(prior, faces, np.ones((2, 3, 3)), np.array([True, False]))
    seen_once = fit.finish(shrink=0.0).deltas
    shrunk = fit.finish(shrink=99.0).deltas
    np.testing.assert_allclose(shrunk, seen_once / 100.0, rtol=1e-6)
    assert not shrunk[1].any()  # an unsupervised control learns nothing


def test_bundled_correction_fits_the_bundled_template() -> None:
    corr = load_correction()
    assert corr is not None, "no bundled prior correction (toporig train --model correction)"
    assert corr.controls == LEARNED
    t = bundled_template()
    head = int((t.group != LASHES).sum())  # the lash cards, appended after it, carry none
    assert (t.group[head:] == LASHES).all()
    assert corr.deltas.shape == (len(LEARNED), head, 3)
    assert corr.meta["template_vertices"] == head
    assert corr.meta["samples"] >= 100 and np.isfinite(corr.deltas).all()
    # a correction, not a second prior: small beside the template's own motion
    assert np.abs(corr.deltas).max() < 0.2 * np.abs(bundled_template().deltas).max()


def test_correction_file_roundtrip_and_rejects_other_files(tmp_path: Path) -> None:
    # distinct values in a strided view (what a per-vertex smoothing returns): safetensors
    # writes raw buffers, so a view saved as it is would come back scrambled
    deltas = np.moveaxis(np.arange(24, dtype=np.float32).reshape(4, 2, 3) / 8, 0, 1)
    assert not deltas.flags["C_CONTIGUOUS"]
    corr = TemplateCorrection(deltas, CONTROLS, {"samples": 3})
    corr.save(tmp_path / "c.safetensors")
    back = load_correction(tmp_path / "c.safetensors")
    assert back.controls == CONTROLS and back.meta == {"samples": 3}
    np.testing.assert_array_equal(back.deltas, corr.deltas)
    with pytest.raises(WeightsError, match="not a TopoRig prior correction"):
        load_correction(bundled_template_path())
    with pytest.raises(WeightsError, match="no such"):
        load_correction(tmp_path / "missing.safetensors")
    (tmp_path / "bad.safetensors").write_bytes(b"\x00" * 40)
    with pytest.raises(WeightsError):
        load_correction(tmp_path / "bad.safetensors")


@pytest.fixture(scope="module")
def one_build(tmp_path_factory) -> tuple[Path, Path]:
    """A tiny build (4 identities) and `toporig train --model correction` on it, once per
    module: (data, run folder)."""
    from typer.testing import CliRunner

    from toporig_cli.cli.app import app

    root = tmp_path_factory.mktemp("correction")
    data = write_synthetic_dataset(root / "data", identities=4)
    run = root / "run"
    res = CliRunner().invoke(app, ["train", "--data", str(data), "--out", str(run), "--model",
                                   "correction"])
    assert res.exit_code == 0, res.output
    return data, run


def test_train_correction_cli_writes_a_loadable_correction(one_build) -> None:
    """`toporig train --model correction` on a tiny build: one prior per training sample."""
    from typer.testing import CliRunner

    from toporig_cli.cli.app import app

    data, run = one_build
    assert not (run / "selection.json").exists()
    corr = load_correction(run / "prior_correction.safetensors")
    assert corr.meta["samples"] == 4  # 2 training identities x 2 streams
    head = int((bundled_template().group != LASHES).sum())  # lash cards: no rows of their own
    assert corr.deltas.shape == (len(LEARNED), head, 3)
    assert np.abs(corr.deltas).max() > 0
    again = CliRunner().invoke(app, ["train", "--data", str(data), "--out", str(run), "--model",
                                     "correction"])
    assert isinstance(again.exception, InputError) and "exists" in str(again.exception)
    from toporig_cli.data.dataset import DataDir
    from toporig_cli.train.correction import fit_correction

    parallel = fit_correction(DataDir(data), jobs=2)  # worker processes, sums merged
    assert parallel.meta["samples"] == 4
    np.testing.assert_allclose(parallel.deltas, corr.deltas, atol=2e-3 * np.abs(corr.deltas).max())


def test_train_correction_adds_up_several_builds(one_build, tmp_path: Path) -> None:
    """Repeated --data: the samples of every build count once; one build's fit differs; the
    fits of the builds one by one add up to it (repeated --sums); the network models refuse
    more than one folder in one line."""
    from typer.testing import CliRunner

    from toporig_cli.cli.app import app

    one, alone_run = one_build
    two = write_synthetic_dataset(tmp_path / "two", identities=5, seed=1)
    res = CliRunner().invoke(app, ["train", "--data", str(one), "--data", str(two), "--out",
                                   str(tmp_path / "run"), "--model", "correction", "--jobs", "2"])
    assert res.exit_code == 0, res.output
    both = load_correction(tmp_path / "run" / "prior_correction.safetensors")
    assert both.meta["samples"] == 2 * (2 + 3) and both.meta["identities"] == 5
    alone = load_correction(alone_run / "prior_correction.safetensors")
    assert not np.allclose(alone.deltas, both.deltas)
    _sums_add_up(alone_run, two, both, tmp_path)
    res = CliRunner().invoke(app, ["train", "--data", str(one), "--data", str(two), "--out",
                                   str(tmp_path / "r2")])
    assert isinstance(res.exception, InputError) and "only --model correction" in str(res.exception)


def _sums_add_up(one_run: Path, two: Path, both, tmp_path: Path) -> None:
    """Repeated --sums: a second build's pass joins the first's without running it again and
    gives what one pass over both builds gives (``both``); a build's sums given twice are
    refused."""
    from typer.testing import CliRunner

    from toporig_cli.cli.app import app
    from toporig_cli.model.correction import SUMS_FILE

    runner = CliRunner()
    res = runner.invoke(app, ["train", "--data", str(two), "--out", str(tmp_path / "two_run"),
                              "--model", "correction"])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["train", "--sums", str(one_run / SUMS_FILE), "--sums",
                              str(tmp_path / "two_run" / SUMS_FILE), "--out",
                              str(tmp_path / "merged"), "--model", "correction"])
    assert res.exit_code == 0, res.output
    merged = load_correction(tmp_path / "merged" / "prior_correction.safetensors")
    assert merged.meta["samples"] == both.meta["samples"]
    assert merged.meta["identities"] == both.meta["identities"]
    np.testing.assert_allclose(merged.deltas, both.deltas, atol=1e-3 * np.abs(both.deltas).max())
    for twice in (one_run, tmp_path / "run"):
        res = runner.invoke(app, ["train", "--sums", str(one_run / SUMS_FILE), "--sums",
                                  str(twice / SUMS_FILE), "--out", str(tmp_path / "x"),
                                  "--model", "correction"])
        assert isinstance(res.exception, WeightsError) and "again" in str(res.exception)
        assert not (tmp_path / "x" / "prior_correction.safetensors").exists()


def test_train_correction_keeps_its_sums_for_another_shrink(one_build, tmp_path: Path) -> None:
    """The sums beside the correction finish again with another --shrink, no pass over the
    heads: the same shrink gives the same correction, a larger one a smaller correction."""
    from typer.testing import CliRunner

    from toporig_cli.cli.app import app
    from toporig_cli.model.correction import SHRINK, SUMS_FILE

    data, run = one_build
    first = load_correction(run / "prior_correction.safetensors")
    sums = run / SUMS_FILE
    for shrink, out in ((SHRINK, "b"), (10 * SHRINK, "c")):
        res = CliRunner().invoke(app, ["train", "--sums", str(sums), "--shrink", str(shrink),
                                       "--out", str(tmp_path / out), "--model", "correction"])
        assert res.exit_code == 0, res.output
    same = load_correction(tmp_path / "b" / "prior_correction.safetensors")
    less = load_correction(tmp_path / "c" / "prior_correction.safetensors")
    np.testing.assert_array_equal(same.deltas, first.deltas)
    assert same.meta["samples"] == first.meta["samples"] == 4
    assert 0 < np.abs(less.deltas).max() < np.abs(first.deltas).max()
    res = CliRunner().invoke(app, ["train", "--sums", str(sums), "--data", str(data), "--out",
                                   str(tmp_path / "d"), "--model", "correction"])
    assert isinstance(res.exception, InputError) and "not both" in str(res.exception)
    for extra in (["--sums", str(sums)], ["--shrink", "10"], ["--select-on", str(data)]):
        res = CliRunner().invoke(app, ["train", "--data", str(data), "--out",
                                       str(tmp_path / "f")] + extra)
        assert isinstance(res.exception, InputError) and "for --model correction" in str(
            res.exception)
    res = CliRunner().invoke(app, ["train", "--data", str(data), "--data", str(data), "--out",
                                   str(tmp_path / "g"), "--model", "correction"])
    assert isinstance(res.exception, InputError) and "same identities" in str(res.exception)
    assert not (tmp_path / "g").exists()
    (tmp_path / "bad.safetensors").write_bytes(b"\x00" * 40)
    for bad in (tmp_path / "bad.safetensors", run / "prior_correction.safetensors"):
        res = CliRunner().invoke(app, ["train", "--sums", str(bad), "--out", str(tmp_path / "e"),
                                       "--model", "correction"])
        assert isinstance(res.exception, WeightsError) and "\n" not in str(res.exception)
        assert not (tmp_path / "e").exists()


def test_a_control_keeps_its_correction_only_where_it_beats_the_prior(tmp_path: Path) -> None:
    """``select_controls`` on a build's val split: a row made harmful is dropped, a row fitted
    on those very heads is kept, every kept control beats the prior on every stream, and a
    dropped control's term is zero. `train --model correction` selects by default and says
    what it dropped in OUT/selection.json with --select-on."""
    import json

    from typer.testing import CliRunner

    from toporig_cli.cli.app import app
    from toporig_cli.data.dataset import DataDir
    from toporig_cli.train.correction import fit_correction, select_controls

    data = DataDir(write_synthetic_dataset(tmp_path / "data", identities=4))
    fitted = fit_correction(data, split="val", shrink=0.0)  # the val heads' own mean error
    harmful = fitted.deltas.copy()
    bad = LEARNED.index("jawOpen")
    harmful[bad] = 50.0 * fitted.deltas[bad] + 0.05
    chosen, table = select_controls(TemplateCorrection(harmful, fitted.controls, fitted.meta),
                                    data)
    assert "jawOpen" in chosen.meta["dropped"] and "jawOpen" not in chosen.controls
    assert chosen.controls, "a correction fitted on the val heads themselves beats the prior"
    assert {r["stream"] for r in table} == {"ict", "transfer"}
    for r in table:
        better = r["mae_mm"] < r["prior_mae_mm"] and r["q95_mm"] < r["prior_q95_mm"]
        assert r["kept"] == (r["control"] in chosen.controls)
        assert better or not r["kept"]
    assert set(chosen.controls) | set(chosen.meta["dropped"]) == set(LEARNED)
    faces = bundled_template().faces
    prior = _prior_on_vertices(faces, np.array([0, 1, 2]), _tilted(), np.zeros((2, 3, 3)))
    prior.controls = ("jawOpen", chosen.controls[0])
    term = chosen.term(prior, faces)
    assert not term[0].any()
    run = tmp_path / "run"
    res = CliRunner().invoke(app, ["train", "--data", str(data.root), "--out", str(run),
                                   "--model", "correction", "--select-on", str(data.root)])
    assert res.exit_code == 0, res.output
    report = json.loads((run / "selection.json").read_text())
    kept = load_correction(run / "prior_correction.safetensors").controls
    assert set(kept) | set(report["dropped"]) == set(LEARNED) and "dropped" in res.output
    assert all(r["kept"] == (r["control"] in kept) for r in report["controls"])


def test_toporig_method_is_the_prior_plus_the_bundled_correction() -> None:
    """What `rig` and `eval` run by default on a real head: the prior at full resolution from
    the refined landmarks (``prior.refine``), plus the bundled correction at every vertex's
    matched template point, its slivers tied."""
    from toporig_cli.core.weld import weld
    from toporig_cli.eval.baselines import Head, TopoRigMethod
    from toporig_cli.io import load_asset
    from toporig_cli.landmarks.pipeline import detect_asset_landmarks
    from toporig_cli.prior.expressions import transfer_expressions
    from toporig_cli.rig.slivers import sliver_groups, tie_slivers

    asset = load_asset(EXAMPLE)
    mesh = weld(asset)
    lm = detect_asset_landmarks(asset, mesh).landmarks
    head = Head(mesh.vertices, mesh.faces, lm.points, lm.up, lm.forward)
    got = TopoRigMethod().predict(head, CONTROLS)
    from toporig_cli.prior.refine import refine_points

    refined = refine_points(mesh.vertices, mesh.faces, lm.points)[0]
    prior = transfer_expressions(mesh.vertices, mesh.faces, refined, CONTROLS)
    term = load_correction().term(prior, bundled_template().faces)
    expected = (prior.deltas + term).astype(np.float32)
    tied = sliver_groups(mesh.vertices, mesh.faces)
    tie_slivers(expected, tied)
    assert 0 < len(tied[0]) < 100
    np.testing.assert_allclose(got, expected, atol=1e-6)
    moved = np.linalg.norm(term, axis=2).max(1)
    shape = np.linalg.norm(prior.deltas, axis=2).max(1)
    # not a new shape; the blink's row is the largest, ~0.4 of the prior's largest lid motion
    # (the prior under-moves dense lid rows: benchmarks/results/correction_selection)
    assert (moved > 0.02 * shape).all() and (moved < 0.5 * shape).all()


def test_a_correction_for_another_template_is_refused_in_one_line() -> None:
    from toporig_cli.model.correction import corrected_deltas

    faces = np.array([[0, 1, 2]])
    prior = _prior_on_vertices(faces, np.array([0, 1, 2]), _tilted(), np.zeros((2, 3, 3)))
    other = TemplateCorrection(np.zeros((2, 3, 3), np.float32), CONTROLS, {})
    with pytest.raises(WeightsError, match="refit it"):
        corrected_deltas(prior, other)


def test_a_correction_of_another_template_is_refused() -> None:
    """A correction whose vertices are not the bundled template's (short by more than its
    appended lash cards) is an error, not a silent misfit."""
    corr = load_correction()
    short = TemplateCorrection(corr.deltas[:, :-10], corr.controls, corr.meta)
    prior = _prior_on_vertices(np.array([[0, 1, 2]]), np.array([0, 1, 2]), _tilted(),
                               np.zeros((len(LEARNED), 3, 3)))
    with pytest.raises(WeightsError, match="refit it"):
        corrected_deltas(prior, short)
