"""Train the prior's template-space correction (``model.correction``) on a built data set.

Every training sample's prior is computed from the landmarks detected on that sample's own
mesh at build time, with ``rig``'s code path (``prior.expressions.transfer_expressions`` and
the bundled template), so the correction learns the errors that happen at inference.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from toporig_cli.controls import LEARNED
from toporig_cli.data.dataset import DataDir
from toporig_cli.eval.protocol import split_records
from toporig_cli.model.correction import SHRINK, CorrectionFit, TemplateCorrection
from toporig_cli.prior.expressions import transfer_expressions
from toporig_cli.prior.template import bundled_template

CHUNK = 8
"""Samples per worker task with ``jobs`` > 1 (progress is reported per task)."""


def fit_correction(data: DataDir | Sequence[DataDir], split: str = "train",
                   limit: int | None = None, shrink: float = SHRINK, jobs: int = 1,
                   on_progress: Callable[[int, int, str], None] | None = None
                   ) -> TemplateCorrection:
    """The shrunk mean prior error of the bundled template over ``split``'s samples of one or
    more built data sets (``accumulate_errors``, then ``CorrectionFit.finish``)."""
    fit, meta = accumulate_errors(data, split, limit, jobs, on_progress)
    return fit.finish(shrink, meta)


def accumulate_errors(data: DataDir | Sequence[DataDir], split: str = "train",
                      limit: int | None = None, jobs: int = 1,
                      on_progress: Callable[[int, int, str], None] | None = None
                      ) -> tuple[CorrectionFit, dict]:
    """The bundled template's prior error summed over ``split``'s samples of one or more built
    data sets (both streams; the first ``limit`` identities of each), in ``jobs`` processes,
    and the fit's meta. Builds made with different seeds hold different identities, so several
    builds add up to a larger training set without rebuilding the first."""
    dirs = [data] if isinstance(data, DataDir) else list(data)
    check_distinct(dirs)
    work = [(d.root, r) for d in dirs for r in split_records(d, split, limit)]
    fit = CorrectionFit(LEARNED, len(bundled_template().vertices))
    done = 0
    if jobs <= 1:
        opened = {d.root: d for d in dirs}
        for root, record in work:
            _add_sample(fit, opened[root], record)
            done += 1
            if on_progress is not None:
                on_progress(done, len(work), record["id"])
    else:
        chunks = [work[i:i + CHUNK] for i in range(0, len(work), CHUNK)]
        # spawn, not fork: a forked child of a process with torch or MediaPipe threads can hang
        with ProcessPoolExecutor(jobs, mp_context=mp.get_context("spawn")) as pool:
            tasks = {pool.submit(_fit_chunk, chunk): chunk for chunk in chunks}
            for task in as_completed(tasks):
                chunk = tasks.pop(task)  # a finished task's sums are freed once merged
                fit.merge(task.result())
                done += len(chunk)
                if on_progress is not None:
                    on_progress(done, len(work), chunk[-1][1]["id"])
    identities = sum(len({int(r["identity"]) for root, r in work if root == d.root})
                     for d in dirs)
    return fit, {"data": ",".join(str(d.root) for d in dirs), "split": split,
                 "identities": identities, "template": bundled_template().name}


def check_distinct(dirs: Sequence[DataDir]) -> None:
    """Refuse a build given twice, or two builds of one seed (the same identities twice)."""
    from toporig_cli.errors import InputError

    roots = [d.root.resolve() for d in dirs]
    seeds = [d.manifest.get("settings", {}).get("seed") for d in dirs]
    for i in range(len(dirs)):
        for j in range(i):
            if roots[i] == roots[j] or (seeds[i] is not None and seeds[i] == seeds[j]):
                raise InputError(f"{dirs[i].root} and {dirs[j].root} hold the same identities "
                                 f"(seed {seeds[i]}): give each build once, with its own seed")


def _add_sample(fit: CorrectionFit, data: DataDir, record: dict) -> None:
    tmpl = bundled_template()
    sample = data.load(record)
    prior = transfer_expressions(np.asarray(sample.vertices, np.float64),
                                 np.asarray(sample.faces, np.int64),
                                 np.asarray(sample.landmarks, np.float64), LEARNED, tmpl)
    fit.add(prior, tmpl.faces, sample.deltas, sample.control_mask)


def _fit_chunk(work: list[tuple[Path, dict]]) -> CorrectionFit:
    """One worker task: the sums of a few (data folder, record) samples."""
    fit = CorrectionFit(LEARNED, len(bundled_template().vertices))
    opened = {root: DataDir(root) for root in {root for root, _ in work}}
    for root, record in work:
        _add_sample(fit, opened[root], record)
    return fit
