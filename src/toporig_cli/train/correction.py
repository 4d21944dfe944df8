"""Train the prior's template-space correction (``model.correction``) on a built data set.

Every training sample's prior is computed from the landmarks detected on that sample's own
mesh at build time, with ``rig``'s code path (``prior.expressions.transfer_expressions`` and
the bundled template), so the correction learns the errors that happen at inference. It has to
be refitted whenever the prior changes. A fit on an older prior adds back errors the prior no
longer makes, and ``tests/test_prior.py`` checks that the bundled one still helps.

``select_controls`` keeps a control's row only where it beats the prior alone on validation
on every stream, the rule the residual's checkpoints follow. Averaged over both streams, one
stream's repeated error can be the other's new one: on 65 val identities the blink and eyeWide
rows help ICT's own topology (blink Q95 -13%) and hurt remeshed heads (MAE +4-6%). Measured
with the shipped fit (benchmarks/results/correction_selection), dropping those four rows moved
the 19 test identities by +1% Q95 on ICT topology and -1% MAE remeshed, so the bundled
correction keeps all 45 rows.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from toporig_cli.controls import LEARNED
from toporig_cli.data.dataset import DataDir
from toporig_cli.eval.metrics import MASK_MM, pair_error
from toporig_cli.eval.protocol import split_records
from toporig_cli.model.correction import SHRINK, CorrectionFit, TemplateCorrection
from toporig_cli.prior.expressions import Prior, transfer_expressions
from toporig_cli.prior.template import LASHES, bundled_template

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
    fit = CorrectionFit(LEARNED, corrected_vertices())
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
                 "identities": identities, "template": bundled_template().name,
                 "seeds": [d.manifest.get("settings", {}).get("seed") for d in dirs]}


def merge_sums(paths: Sequence[Path]) -> tuple[CorrectionFit, dict]:
    """The error sums of several earlier fits (``CorrectionFit.save`` files) added up, and their
    meta: a new build's pass joins the earlier ones without running them again. Refuses a
    build counted in two of them (the same folder or seed) and sums of another template."""
    from toporig_cli.errors import WeightsError

    fit, meta = CorrectionFit.load(paths[0])
    roots = set(str(meta.get("data", "")).split(",")) - {""}
    seeds = {s for s in meta.get("seeds", []) if s is not None}
    for path in paths[1:]:
        more, extra = CorrectionFit.load(path)
        their_roots = set(str(extra.get("data", "")).split(",")) - {""}
        their_seeds = {s for s in extra.get("seeds", []) if s is not None}
        twice = sorted(roots & their_roots) + [f"seed {s}" for s in sorted(seeds & their_seeds)]
        if twice:
            raise WeightsError(f"{path}: counts {', '.join(twice)} again; give each build's "
                               "sums once")
        if more.controls != fit.controls or more.num.shape != fit.num.shape \
                or extra.get("template") != meta.get("template"):
            raise WeightsError(f"{path}: sums of other controls or another template than "
                               f"{paths[0]}'s")
        fit.merge(more)
        roots |= their_roots
        seeds |= their_seeds
        meta = {**meta, "data": ",".join([meta.get("data", ""), extra.get("data", "")]),
                "identities": meta.get("identities", 0) + extra.get("identities", 0),
                "seeds": list(meta.get("seeds", [])) + list(extra.get("seeds", []))}
    return fit, meta


def corrected_vertices() -> int:
    """How many of the bundled template's vertices the correction covers: all but the lash
    cards appended at its end, which take their motion from the lids (``prior.lashes``)."""
    group = bundled_template().group
    n = int((group != LASHES).sum())
    if (group[n:] != LASHES).any():
        raise ValueError("the template's lash cards are not at its end")
    return n


def select_controls(corr: TemplateCorrection, data: DataDir, split: str = "val",
                    limit: int | None = None,
                    on_progress: Callable[[int, int, str], None] | None = None
                    ) -> tuple[TemplateCorrection, list[dict]]:
    """``corr`` with the rows dropped of the controls whose corrected prior is not below the
    prior alone in both MAE and Q95 (eval's protocol, > 0.01 mm) on every stream of ``split``
    (its first ``limit`` identities), and the per-control table behind the choice: rows of
    {control, stream, prior_mae_mm, prior_q95_mm, mae_mm, q95_mm, pairs, kept}."""
    tmpl = bundled_template()
    sums: dict[tuple[str, str], np.ndarray] = {}
    records = split_records(data, split, limit)
    for done, record in enumerate(records, 1):
        sample = data.load(record)
        prior = _sample_prior(sample)
        corrected = prior.deltas + corr.term(prior, tmpl.faces)
        for k in np.flatnonzero(sample.control_mask):
            ref = sample.deltas[k].astype(np.float64)
            before = pair_error(prior.deltas[k], ref, sample.mm_scale, MASK_MM)
            after = pair_error(corrected[k], ref, sample.mm_scale, MASK_MM)
            if before.count:
                key = (LEARNED[k], sample.stream)
                row = np.array([before.mae, before.q95, after.mae, after.q95, 1.0])
                sums[key] = sums.get(key, 0.0) + row
        if on_progress is not None:
            on_progress(done, len(records), record["id"])
    table = []
    for (control, stream), total in sorted(sums.items()):
        mean = total[:4] / total[4]
        table.append({"control": control, "stream": stream, "prior_mae_mm": mean[0],
                      "prior_q95_mm": mean[1], "mae_mm": mean[2], "q95_mm": mean[3],
                      "pairs": int(total[4])})
    losing = {r["control"] for r in table
              if not (r["mae_mm"] < r["prior_mae_mm"] and r["q95_mm"] < r["prior_q95_mm"])}
    for r in table:
        r["kept"] = r["control"] not in losing
    keep = [c for c in corr.controls if c not in losing and any(
        r["control"] == c for r in table)]
    return corr.restricted(tuple(keep), {"selected_on": f"{data.root}:{split}",
                                         "dropped": sorted(set(corr.controls) - set(keep))}), table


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


def _sample_prior(sample) -> Prior:
    """The prior of a data sample, from the landmarks detected on its own mesh, refined as
    ``rig`` refines them (``prior.refine``)."""
    from toporig_cli.prior.refine import refine_points

    vertices = np.asarray(sample.vertices, np.float64)
    faces = np.asarray(sample.faces, np.int64)
    landmarks = refine_points(vertices, faces, sample.landmarks)[0]
    return transfer_expressions(vertices, faces, landmarks, LEARNED, bundled_template())


def _add_sample(fit: CorrectionFit, data: DataDir, record: dict) -> None:
    sample = data.load(record)
    fit.add(_sample_prior(sample), bundled_template().faces, sample.deltas, sample.control_mask)


def _fit_chunk(work: list[tuple[Path, dict]]) -> CorrectionFit:
    """One worker task: the sums of a few (data folder, record) samples."""
    fit = CorrectionFit(LEARNED, corrected_vertices())
    opened = {root: DataDir(root) for root in {root for root, _ in work}}
    for root, record in work:
        _add_sample(fit, opened[root], record)
    return fit
