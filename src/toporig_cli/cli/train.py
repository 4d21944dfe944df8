"""`toporig train`: rebuild the model from a data set made by `toporig data build`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Optional

import typer

from toporig_cli.cli.app import app
from toporig_cli.cli.common import console, progress
from toporig_cli.errors import InputError
from toporig_cli.train.config import TrainConfig

_DEFAULTS = TrainConfig(data=Path("."), out=Path("."))


@app.command("train")
def train_cli(
    out: Annotated[Path, typer.Option("--out", help="Run folder: checkpoints, log, curves.")],
    data: Annotated[Optional[list[Path]], typer.Option(
        "--data", help="Folder made by `toporig data build`. --model correction takes several "
                       "(repeat --data): builds of different seeds add up.",
        exists=True, file_okay=False, metavar="DIR")] = None,
    model: Annotated[str, typer.Option(
        help="toporig: learn a residual on top of the correspondence prior (the default rig); "
             "paper: the paper's network, predicting displacements outright; correction: the "
             "prior's mean error in the template's space (OUT/prior_correction.safetensors).")
    ] = _DEFAULTS.model,
    stage: Annotated[int, typer.Option(help="1: mesh supervision. 2: from a stage-1 --init, adds "
                                            "eyelid image supervision and refinement streams.",
                                       min=1, max=2)] = 1,
    init: Annotated[Optional[Path], typer.Option(help="Start from these weights (.safetensors).",
                                                 exists=True, dir_okay=False)] = None,
    epochs: Annotated[int, typer.Option(help="Passes over the training meshes.", min=1)] = _DEFAULTS.epochs,
    batch: Annotated[int, typer.Option(help="AU queries per optimizer step (fewer on big meshes, "
                                              "see --vertex-budget).", min=1)] = _DEFAULTS.batch,
    vertex_budget: Annotated[int, typer.Option(help="Vertices x AU queries per forward pass.")] = _DEFAULTS.vertex_budget,
    width: Annotated[int, typer.Option(help="Hidden width of every MLP.", min=8)] = _DEFAULTS.width,
    dropout: Annotated[float, typer.Option(help="Dropout of every MLP (paper: 0.3).", min=0.0,
                                           max=0.9)] = _DEFAULTS.dropout,
    lr: Annotated[Optional[float], typer.Option(help="Peak learning rate (default 5e-4).")] = None,
    device: Annotated[str, typer.Option(help="cpu or cuda.")] = _DEFAULTS.device,
    seed: Annotated[int, typer.Option()] = _DEFAULTS.seed,
    val_meshes: Annotated[int, typer.Option(help="Validation meshes, spread over the val split.",
                                            min=1)] = _DEFAULTS.val_meshes,
    threads: Annotated[Optional[int], typer.Option(help="CPU threads for torch (default: all).",
                                                   min=1)] = None,
    max_minutes: Annotated[Optional[float], typer.Option(help="Stop after this much training time.")] = None,
    streams: Annotated[str, typer.Option(help="Comma list of streams: ict,transfer (ablations).")] = "ict,transfer",
    data_fraction: Annotated[float, typer.Option(help="Fraction of training identities (ablations).",
                                                 min=0.01, max=1.0)] = 1.0,
    no_landmarks: Annotated[bool, typer.Option("--no-landmarks", help="Ablation: zero landmark features.")] = False,
    no_fourier: Annotated[bool, typer.Option("--no-fourier", help="Ablation: zero Fourier features.")] = False,
    resume: Annotated[bool, typer.Option("--resume", help="Continue from OUT's last checkpoint.")] = False,
    image_pairs: Annotated[Optional[Path], typer.Option(
        "--image-pairs", file_okay=False, exists=True,
        help="Stage 2: image pairs DIR/SAMPLE_ID/{camera.json, neutral.png, CONTROL.png} "
             "(e.g. edited images); default: rendered into OUT/image_pairs.")] = None,
    image_meshes: Annotated[int, typer.Option(help="Stage 2: training meshes to render image "
                                                    "pairs for (0: all).", min=0)] = _DEFAULTS.image_meshes,
    jobs: Annotated[int, typer.Option(help="--model correction: worker processes.", min=1)] = 1,
    shrink: Annotated[Optional[float], typer.Option(
        help="--model correction: pseudo-count of zero error added to every template point's "
             "mean (more: a smaller correction; default 300).", min=0.0)] = None,
    sums: Annotated[Optional[list[Path]], typer.Option(
        help="--model correction: finish from the error sums of an earlier fit "
             "(RUN/correction_sums.safetensors) with another --shrink, instead of a pass "
             "over --data; repeat to add up the fits of several builds.", exists=True,
        dir_okay=False)] = None,
    select_on: Annotated[Optional[Path], typer.Option(
        "--select-on", help="--model correction: a build whose val split decides which controls "
                            "keep their correction (those that beat the prior alone on every "
                            "stream, in MAE and Q95); OUT/selection.json holds the table.",
        exists=True, file_okay=False, metavar="DIR")] = None,
) -> None:
    """Train TopoRig (AdamW, clip 1, cosine LR to 1e-6; paper App. B).

    The default --model toporig learns a residual on top of the correspondence prior (computed
    per sample from its own detected landmarks, plus the bundled template-space correction, as
    `toporig rig` does): step 0 is that prior, and a checkpoint is kept only if it beats the
    prior on validation on every stream.

    --model correction fits that template-space correction instead: the prior's mean error per
    template vertex over the training split, one pass, written to
    OUT/prior_correction.safetensors (ship it as weights/prior_correction.safetensors; measure
    it first with `toporig eval --correction FILE`). The error sums go beside it
    (OUT/correction_sums.safetensors): `--sums FILE --shrink S` finishes them again with
    another shrink in seconds, to choose it on validation. With --select-on DIR, a control
    keeps its correction only where it beats the prior alone on DIR's val split on every
    stream, in MAE and Q95 (OUT/selection.json: the per-control table and what was dropped).

    Writes OUT/best.safetensors (+ .json: config, controls, validation MAE/Q95 in mm beside zero
    displacement), OUT/last.safetensors, OUT/log.jsonl and OUT/curves.png. Checkpoints every few
    minutes; --resume continues after a kill. Under `torchrun --nproc-per-node N` it trains with
    DDP (gloo on CPU, NCCL on CUDA).

    Stage 2 renders (or reads, --image-pairs) a neutral and an expressed view per eye-region
    control, detects eyelid landmarks on both and takes dense optical flow between them.

    Example: toporig train --data data/ --out runs/r1 --epochs 20

    Then: toporig train --data data/ --out runs/r2 --stage 2 --init runs/r1/best.safetensors --epochs 10

    Example: toporig train --data data/ --data data2/ --out runs/c1 --model correction
    """
    from toporig_cli.train.loop import train
    from toporig_cli.train.report import plot_curves

    data = data or []
    if model == "correction":
        _train_correction(data, out, jobs, shrink, sums, select_on)
        return
    if model not in ("toporig", "paper"):
        raise InputError(f"--model must be toporig, paper or correction, got {model!r}")
    if len(data) != 1:
        raise InputError(f"--model {model} trains on one --data folder (got {len(data)}); "
                         "only --model correction takes several")
    if sums or shrink is not None or select_on is not None:
        raise InputError("--sums, --shrink and --select-on are for --model correction")
    cfg = TrainConfig(data=data[0], out=out, model=model, stage=stage, init=init, epochs=epochs, batch=batch,
                      vertex_budget=vertex_budget, width=width, dropout=dropout, lr=lr, device=device, seed=seed, threads=threads,
                      val_meshes=val_meshes,
                      max_minutes=max_minutes, streams=tuple(s for s in streams.split(",") if s),
                      data_fraction=data_fraction, landmarks=not no_landmarks,
                      fourier=not no_fourier, resume=resume, image_pairs=image_pairs,
                      image_meshes=image_meshes)
    cfg.check()
    with progress() as bar:
        task = bar.add_task("training", total=None, info="loading data")
        state = train(cfg, on_progress=lambda done, total, info: bar.update(
            task, completed=done, total=total, info=info),
            on_images=lambda done, total: bar.update(task, completed=done, total=total,
                                                     info="rendering image pairs"))
    plot_curves(out / "log.jsonl", out / "curves.png")
    console.print(f"done: {state['step']} steps in {state['elapsed_s'] / 60:.1f} min; "
                  f"best validation MAE {state['best_val_mae']} mm -> {out / 'best.safetensors'}")
    console.print(json.dumps(state))


def _train_correction(data: list[Path], out: Path, jobs: int, shrink: float | None,
                      sums: list[Path] | None, select_on: Path | None) -> None:
    """--model correction: one pass over the training splits (the prior of every sample), its
    sums kept beside the correction; or, with ``sums`` (one or more, added up), just the
    finish. Then, with
    ``select_on``, only the controls that beat the prior on its val split keep their rows."""
    from toporig_cli.data.dataset import DataDir
    from toporig_cli.model.correction import FILE, SHRINK, SUMS_FILE
    from toporig_cli.train.correction import (accumulate_errors, check_distinct, merge_sums,
                                              select_controls)

    if bool(data) == bool(sums):
        raise InputError("--model correction needs --data (one or more) or --sums, not both")
    target = out / FILE
    if target.exists():
        raise InputError(f"{target} exists; remove it or pick another --out")
    if sums:
        fit, meta = merge_sums(sums)
        meta = dict(meta, sums=",".join(str(p) for p in sums))
        out.mkdir(parents=True, exist_ok=True)
    else:
        builds = [DataDir(d) for d in data]
        check_distinct(builds)
        out.mkdir(parents=True, exist_ok=True)
        with progress() as bar:
            task = bar.add_task("prior correction", total=None, info="")
            fit, meta = accumulate_errors(builds, jobs=jobs,
                                          on_progress=lambda done, total, info: bar.update(
                                              task, completed=done, total=total, info=info))
        fit.save(out / SUMS_FILE, meta)
    corr = fit.finish(SHRINK if shrink is None else shrink, meta)
    if select_on is not None:
        with progress() as bar:
            task = bar.add_task("selecting controls", total=None, info="")
            corr, table = select_controls(corr, DataDir(select_on),
                                          on_progress=lambda done, total, info: bar.update(
                                              task, completed=done, total=total, info=info))
        (out / "selection.json").write_text(json.dumps(
            {"selected_on": corr.meta["selected_on"], "dropped": corr.meta["dropped"],
             "controls": table}, indent=1))
        console.print(f"kept the correction of {len(corr.controls)} controls; dropped "
                      f"{', '.join(corr.meta['dropped']) or 'none'} (not better than the prior "
                      f"on {select_on}'s val split on every stream)")
    corr.save(target)
    console.print(f"{target}: {corr.meta['samples']} samples, "
                  f"{corr.meta['identities']} identities, shrink {corr.meta['shrink']:g}")
