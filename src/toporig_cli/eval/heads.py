"""Score rigging methods perceptually on unrigged heads (``toporig eval --heads``).

Dimension letters: V welded vertices, C = 45 learned controls.

Heads without a reference rig have no displacement answer to compare against, so the measure of
rig quality is ``toporig check``'s perceptual rule (``eval.check``): every method rigs the
head's 45 learned controls (gaze is rigid, no method's job) and its targets are checked exactly
as ``toporig check`` checks a rigged file: framed on the face, a target moving under
``DEAD_FRACTION`` of the face height is dead. Landmarks are detected once per head and shared by
the methods and the check, so every method sees the same head, frame and camera. ``zero`` is
all dead (score 0): a sanity floor. The check also tests each target for folding or tearing
(``eval.metrics.folded_or_torn``, as ``eval --data`` does), which needs no answer either.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from toporig_cli import controls as ctl
from toporig_cli.errors import batch_error
from toporig_cli.eval.baselines import Head, Method
from toporig_cli.eval.check import CheckReport, LoadedRig, check_rig


@dataclass
class HeadScore:
    """One head's results.

    Attributes:
        path: the head file.
        reports: method -> its check report (methods that rigged the head).
        seconds: method -> seconds its prediction of the 45 controls took.
        failures: method -> why it could not rig the head.
        error: why the head itself could not be scored (unreadable, no face), else "".
    """

    path: str
    reports: dict[str, CheckReport] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)
    failures: dict[str, str] = field(default_factory=dict)
    error: str = ""


@dataclass
class HeadsRun:
    """Every head's results for the methods, in ``methods`` order."""

    methods: tuple[str, ...]
    heads: list[HeadScore]

    def summary(self) -> dict[str, dict]:
        """Per method: mean score over the heads it was scored on, passing and checkable
        controls summed over heads, mean share of the eye its blinks leave showing at full
        weight (``eval.lid_closure``; NaN where no eye was found), share of its targets that
        fold or tear, mean prediction seconds per head, heads scored/failed."""
        out = {}
        for m in self.methods:
            reps = [h.reports[m] for h in self.heads if m in h.reports]
            scores = np.array([r.score for r in reps], np.float64)
            ok = np.isfinite(scores)
            secs = [h.seconds[m] for h in self.heads if m in h.seconds]
            shut = [v for r in reps for v in r.blinks_open.values()]
            torn = sum(len(r.torn) for r in reps), sum(len(r.rows) for r in reps)
            out[m] = {"score": float(scores[ok].mean()) if ok.any() else float("nan"),
                      "passed": sum(sum(c.passed for c in r.checkable) for r in reps),
                      "checkable": sum(len(r.checkable) for r in reps),
                      "blink_open": float(np.mean(shut)) if shut else float("nan"),
                      "folded_torn": torn[0] / torn[1] if torn[1] else float("nan"),
                      "seconds_per_head": float(np.mean(secs)) if secs else float("nan"),
                      "heads": len(reps),
                      "failed": sum(m in h.failures for h in self.heads)}
        return out

    def to_json(self) -> dict:
        """A JSON-ready dict: the per-method summary and every head's reports."""
        return {"format": "toporig-eval-heads/1", "controls": list(ctl.LEARNED),
                "methods": self.summary(),
                "heads": [{"path": h.path, "error": h.error, "seconds": h.seconds,
                           "failures": h.failures,
                           "reports": {m: r.to_json() for m, r in h.reports.items()}}
                          for h in self.heads]}


def load_head(path: Path, up: np.ndarray | None = None, forward: np.ndarray | None = None
              ) -> tuple[Head, LoadedRig]:
    """Read and weld a head, detect its landmarks (orientation searched unless given).

    Returns the methods' input and a ``LoadedRig`` of the neutral (no targets yet) that carries
    the shading and landmarks the check frames and scales with.
    """
    from toporig_cli.core.weld import weld
    from toporig_cli.io import load_asset
    from toporig_cli.landmarks.pipeline import detect_asset_landmarks

    asset = load_asset(path)
    welded = weld(asset)
    det = detect_asset_landmarks(asset, welded, up=up, forward=forward)
    lm = det.landmarks
    head = Head(welded.vertices, welded.faces, lm.points, lm.up, lm.forward, Path(path).name,
                rig_inputs=(welded, lm))
    neutral = LoadedRig(Path(path), welded.vertices, welded.faces, [], np.zeros((0, 0, 3)),
                        det.shading or {}, lm, welded)
    return head, neutral


def score_head(path: Path, methods: Sequence[Method], up: np.ndarray | None = None,
               forward: np.ndarray | None = None,
               on_target: Callable[[str], None] | None = None) -> HeadScore:
    """Rig one head with every method and check each rig's 45 learned targets.

    A method that raises is recorded in ``failures`` (``errors.batch_error``); the
    head's own errors (file, landmarks, no face for the classifier) propagate.
    ``on_target(info)`` is called once per control per method (failed methods included) for
    progress.
    """
    head, neutral = load_head(path, up, forward)
    res = HeadScore(str(path))
    names = list(ctl.LEARNED)
    for m in methods:
        t0 = time.perf_counter()
        try:
            deltas = np.asarray(m.predict(head, ctl.LEARNED), np.float64)  # (C, V, 3)
        except Exception as exc:  # noqa: BLE001 - one method's bug must not lose the batch
            res.failures[m.name] = batch_error(exc)
            if on_target is not None:
                for _ in names:
                    on_target(f"{m.name} failed")
            continue
        res.seconds[m.name] = time.perf_counter() - t0
        rig = replace(neutral, names=names, deltas=deltas)
        res.reports[m.name] = check_rig(
            rig, on_target=None if on_target is None else lambda c, m=m.name: on_target(
                f"{m} {c}"))
    return res


def evaluate_heads(paths: Sequence[Path], methods: Sequence[Method],
                   up: np.ndarray | None = None, forward: np.ndarray | None = None,
                   on_progress: Callable[[int, int, str], None] | None = None) -> HeadsRun:
    """``score_head`` on every head; a head that cannot be scored (or a method that fails on
    it) is recorded, as one line, and the batch goes on; the first error is re-raised when no
    head could be scored. ``on_progress(done, total, info)`` counts checked controls over heads
    x methods x 45."""
    total = len(paths) * len(methods) * len(ctl.LEARNED)
    done = 0
    heads: list[HeadScore] = []
    first: Exception | None = None

    def tick(info: str) -> None:
        nonlocal done
        done += 1
        if on_progress is not None:
            on_progress(done, total, info)

    for path in paths:
        start = done
        try:
            heads.append(score_head(Path(path), methods, up, forward,
                                    lambda info, p=Path(path).name: tick(f"{p}: {info}")))
        except Exception as exc:  # noqa: BLE001 - one head's bug must not lose the batch
            first = first or exc
            heads.append(HeadScore(str(path), error=batch_error(exc)))
            done = start + len(methods) * len(ctl.LEARNED)
            if on_progress is not None:
                on_progress(done, total, f"{Path(path).name} failed")
    if all(h.error for h in heads) and first is not None:
        raise first
    return HeadsRun(tuple(m.name for m in methods), heads)


def heads_markdown(run: HeadsRun) -> str:
    """The per-method summary table, the per-head score table and each rig's failing
    controls, as Markdown."""
    summ = run.summary()
    lines = ["# TopoRig perceptual evaluation on unrigged heads", "",
             f"Each method rigs the {len(ctl.LEARNED)} learned controls of every head; each "
             "target is checked with `toporig check`'s rule (MediaPipe blendshape classifier, "
             "face-framed renders). Score = passing / checkable controls; the method's score is "
             "the mean over heads. Folded/torn = share of the targets with more than 0.5% of "
             "their moving faces flipped or an edge stretched past 3x.", "",
             "| method | mean score | passed / checkable | eye open at full blink | "
             "folded/torn | heads | s / head |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for m, s in summ.items():
        lines.append(f"| {m} | {s['score']:.3f} | {s['passed']} / {s['checkable']} | "
                     f"{share_percent(s['blink_open'])} | {share_percent(s['folded_torn'])} | "
                     f"{s['heads']} | {s['seconds_per_head']:.2f} |")
    lines += ["", "| head | " + " | ".join(run.methods) + " |",
              "|---|" + "---:|" * len(run.methods)]
    for h in run.heads:
        cells = [f"{h.reports[m].score:.3f}" if m in h.reports else "failed"
                 for m in run.methods]
        lines.append(f"| {Path(h.path).name} | " + " | ".join(cells) + " |")
    lines.append("")
    for h in run.heads:
        lines.append(f"## {Path(h.path).name}")
        lines.append("")
        if h.error:
            lines.append(f"- not scored: {h.error}")
        lines += [f"- {m}: {r.summary()}" for m, r in h.reports.items()]
        lines += [f"- {m} failed: {err}" for m, err in h.failures.items()]
        lines.append("")
    return "\n".join(lines)


__all__ = ["HeadScore", "HeadsRun", "evaluate_heads", "heads_markdown", "load_head",
           "score_head"]


def share_percent(share: float) -> str:
    """A share as a whole percentage, blank when not measured."""
    return f"{100 * share:.0f}%" if np.isfinite(share) else ""
