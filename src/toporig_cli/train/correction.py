"""Train the prior's template-space correction (``model.correction``) on a built data set.

Every training sample's prior is computed from the landmarks detected on that sample's own
mesh at build time, with ``rig``'s code path (``prior.expressions.transfer_expressions`` and
the bundled template), so the correction learns the errors that happen at inference.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable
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


def fit_correction(data: DataDir, split: str = "train", limit: int | None = None,
                   shrink: float = SHRINK, jobs: int = 1,
                   on_progress: Callable[[int, int, str], None] | None = None
                   ) -> TemplateCorrection:
    """The shrunk mean prior error of the bundled template over ``split``'s samples (both
    streams; the first ``limit`` identities), in ``jobs`` processes."""
    records = split_records(data, split, limit)
    fit = CorrectionFit(LEARNED, len(bundled_template().vertices))
    done = 0
    if jobs <= 1:
        for record in records:
            _add_sample(fit, data, record)
            done += 1
            if on_progress is not None:
                on_progress(done, len(records), record["id"])
    else:
        chunks = [records[i:i + CHUNK] for i in range(0, len(records), CHUNK)]
        # spawn, not fork: a forked child of a process with torch or MediaPipe threads can hang
        with ProcessPoolExecutor(jobs, mp_context=mp.get_context("spawn")) as pool:
            tasks = {pool.submit(_fit_chunk, data.root, chunk): chunk for chunk in chunks}
            for task in as_completed(tasks):
                fit.merge(task.result())
                done += len(tasks[task])
                if on_progress is not None:
                    on_progress(done, len(records), tasks[task][-1]["id"])
    return fit.finish(shrink, {"data": str(data.root), "split": split,
                               "identities": len({int(r["identity"]) for r in records}),
                               "template": bundled_template().name})


def _add_sample(fit: CorrectionFit, data: DataDir, record: dict) -> None:
    tmpl = bundled_template()
    sample = data.load(record)
    prior = transfer_expressions(np.asarray(sample.vertices, np.float64),
                                 np.asarray(sample.faces, np.int64),
                                 np.asarray(sample.landmarks, np.float64), LEARNED, tmpl)
    fit.add(prior, tmpl.faces, sample.deltas, sample.control_mask)


def _fit_chunk(root: Path, records: list[dict]) -> CorrectionFit:
    """One worker task: the sums of a few samples."""
    data = DataDir(root)
    fit = CorrectionFit(LEARNED, len(bundled_template().vertices))
    for record in records:
        _add_sample(fit, data, record)
    return fit
