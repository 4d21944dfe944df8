"""The bad-input fuzz, CI subset: two seeded mutants of every class (benchmarks/fuzz_mutants.py)
through ``toporig rig`` in-process. Each must be answered cleanly: exit 0 with a
validator-clean GLB, or exit 2-6 with one error line, no traceback, nothing left behind and
the input's bytes unchanged. benchmarks/fuzz.py runs several hundred, one process each."""

from __future__ import annotations

import functools
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))
from fuzz_mutants import CLASSES, Mutant, hashes, mutants, verdict, write_mutant  # noqa: E402

PER_CLASS = 2
CHEAP = ("--no-mouth", "--no-gaze", "--controls", "jawOpen")


@functools.cache
def subset() -> tuple[Mutant, ...]:
    """The first PER_CLASS mutants of each class in the seeded stream (the same every run)."""
    picked: dict[str, list[Mutant]] = {c: [] for c in CLASSES}
    for m in mutants(600, seed=15):
        if len(picked[m.klass]) < PER_CLASS:
            picked[m.klass].append(m)
        if all(len(v) == PER_CLASS for v in picked.values()):
            break
    return tuple(m for c in CLASSES for m in picked[c])


def _run(args: list[str], capsys, monkeypatch) -> tuple[int, str]:
    """``main()`` in-process: (exit code, stderr); an escaping exception is a traceback."""
    from test_bad_input import _main

    try:
        code, _, err = _main(args, capsys, monkeypatch)
    except Exception as exc:  # noqa: BLE001 - what the console script would print
        return 70, f"Traceback (in-process): {type(exc).__name__}: {exc}"
    return code, err


@pytest.fixture(scope="module")
def landmarks(tmp_path_factory):
    """Each seed's landmarks, detected on first use, so accepted mutants rig quickly."""
    folder = tmp_path_factory.mktemp("landmarks")
    cache: dict[str, Path] = {}

    def get(seed: str) -> Path:
        if seed not in cache:
            from toporig_cli.cli.app import main

            out = folder / f"{seed}.json"
            sys_argv = sys.argv
            sys.argv = ["toporig", "landmarks", str(REPO / "examples" / seed), "-o", str(out)]
            try:
                main()
            except SystemExit as exc:
                assert not exc.code, f"landmarks failed on the seed {seed}"
            finally:
                sys.argv = sys_argv
            cache[seed] = out
        return cache[seed]
    return get


def test_subset_covers_every_class():
    assert {m.klass for m in subset()} == set(CLASSES)
    assert 24 <= len(subset()) <= 40


@pytest.mark.parametrize("m", subset(), ids=lambda m: m.name)
def test_mutant_answered_cleanly(m, tmp_path, capsys, monkeypatch, landmarks):
    from toporig_cli.export.validate import ValidatorMissing, find_validator, validate_gltf

    try:
        find_validator()
    except ValidatorMissing as exc:
        pytest.skip(str(exc))
    mesh = write_mutant(m, tmp_path / "in")
    out = tmp_path / "out" / "rigged.glb"
    out.parent.mkdir()
    before = hashes(mesh.parent, m.files)
    lm = landmarks(m.seed)
    capsys.readouterr()
    code, err = _run(["rig", str(mesh), "-o", str(out), *CHEAP, "--landmarks", str(lm)],
                      capsys, monkeypatch)
    errors = (int(validate_gltf(out)["issues"]["numErrors"]) if code == 0 and out.is_file()
              else None)
    result = verdict(code, err, mesh, out, before, errors)
    assert result in ("ok", "rejected"), f"{m.klass}: {result} (exit {code}): {err}"
