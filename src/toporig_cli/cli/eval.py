"""``toporig eval``: the paper's §4.1 protocol on a data split, against reference rigs, or the
perceptual check score on unrigged heads."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from toporig_cli.cli.app import app
from toporig_cli.cli.common import console, console_err, progress


@app.command("eval")
def eval_cli(
    data: Annotated[Path | None, typer.Option(
        help="A data directory written by `toporig data build`.", exists=True,
        file_okay=False)] = None,
    reference: Annotated[list[Path] | None, typer.Option(
        "--reference", help="A rigged .glb/.gltf whose morph targets (ICT or ARKit names) are "
        "the answer; repeat for several.", exists=True, dir_okay=False)] = None,
    heads: Annotated[list[str] | None, typer.Option(
        "--heads", metavar="PATH", help="Unrigged heads to score perceptually: a .obj/.glb/.gltf/.ply file or a "
        "folder of them; repeat for several.")] = None,
    weights: Annotated[Path | None, typer.Option(
        help="Network weights (.safetensors + .json sidecar); default: the bundled weights.",
        exists=True, dir_okay=False)] = None,
    correction: Annotated[Path | None, typer.Option(
        help="toporig's prior correction (`toporig train --model correction`); default: the "
             "bundled one.", exists=True, dir_okay=False)] = None,
    split: Annotated[str, typer.Option(help="Data split to score.")] = "test",
    methods: Annotated[str, typer.Option(
        help="Comma-separated methods: toporig (the shipped model), toporig-paper (the paper's "
             "network), prior (toporig's step 0: the prior without its correction), transfer "
             "(fit-and-transfer), rbf (landmark-RBF transfer), zero. zero is always added.")
    ] = "toporig,transfer,rbf,zero",
    out: Annotated[Path, typer.Option(help="Folder for results.json/.md, per_control.csv and "
                                           "maps/*.png (--reference: reference.json/.md, "
                                           "--heads: heads.json/.md).",
                                      file_okay=False)] = Path("eval-results"),
    limit: Annotated[int | None, typer.Option(
        help="Score only the split's first N identities (both streams).", min=1)] = None,
    ict: Annotated[Path | None, typer.Option(
        help="ICT FaceKit folder for the transfer/rbf baselines (default: $TOPORIG_ICT, then "
             "the user cache).")] = None,
    maps: Annotated[int, typer.Option(help="Samples that get error-map renders.", min=0)] = 2,
    scale_by: Annotated[str, typer.Option(
        help="Reference mode: 'height' (240 mm head) or 'eyes' (outer eye corners 90 mm, for "
             "face-only masks).")] = "height",
    semantic: Annotated[bool, typer.Option(
        help="Reference mode: MediaPipe blendshape-classifier check of every target.")] = True,
    up: Annotated[str | None, typer.Option(
        help="Reference and heads modes: the heads' up axis (searched when not given).")] = None,
    forward: Annotated[str | None, typer.Option(
        help="Reference and heads modes: the direction the faces look.")] = None,
    device: Annotated[str, typer.Option(help="Torch device for the network.")] = "cpu",
) -> None:
    """Score rigging methods with the paper's protocol (§4.1) and write the tables.

    With `--data`: every method rigs each test head of the split (both streams: ICT topology
    and remeshed), errors on displacement fields at 240 mm head height (extent along the up
    axis), vertices moving > 0.01 mm (and > 1 mm), coordinate-wise MAE and Q95 of Euclidean
    error averaged over identity-control pairs; zero displacement always beside, each method as
    a fraction of it; seconds per head.

    With `--reference`: each method rigs the reference's neutral and is scored per target
    against the reference's own targets (raw and after the best per-target gain), plus a
    MediaPipe blendshape-classifier check of each target.

    With `--heads`: heads with no reference rig. Each method rigs the 45 learned controls of
    every head and each target is scored with `toporig check`'s perceptual rule; a method's
    score is the mean over heads of its passing share of checkable controls (zero scores 0).

    Example: toporig eval --data data/ --split test --limit 3 --out results/

    Example: toporig eval --heads heads/ --methods toporig,rbf --out results/
    """
    from toporig_cli.errors import InputError
    from toporig_cli.eval.baselines import make_methods, parse_methods

    if (data is not None) + bool(reference) + bool(heads) != 1:
        raise InputError("give exactly one of --data DIR, --reference RIGGED.glb or "
                         "--heads HEADS")
    names = parse_methods(methods)
    built = make_methods(names, weights, ict, device, correction)
    weights_label = ((str(weights) if weights else "bundled")
                     + (f", correction {correction}" if correction else "")
                     if "toporig" in names else "-")
    if data is not None:
        _eval_data(data, built, split, limit, out, maps, weights_label)
    elif heads:
        _eval_heads(heads, built, out, up, forward)
    else:
        _eval_reference(list(reference or []), built, out, scale_by, semantic, up, forward)


TABLE_WIDTH = 120


def _wide():
    """The stdout console, or one ``TABLE_WIDTH`` wide when stdout is narrower (tables are
    unreadable when rich squeezes them)."""
    from rich.console import Console

    if console.width >= TABLE_WIDTH:
        return console
    return Console(width=TABLE_WIDTH, force_terminal=console.is_terminal)


def _eval_data(data: Path, built: list, split: str, limit: int | None, out: Path, maps: int,
               weights_label: str) -> None:
    from toporig_cli.data.dataset import DataDir
    from toporig_cli.eval.protocol import evaluate_data
    from toporig_cli.eval.report import rich_table, write_report

    dd = DataDir(data)
    with progress(transient=True) as bar:
        task = bar.add_task("eval", total=None, info="")

        def tick(done: int, total: int, info: str) -> None:
            bar.update(task, completed=done, total=total, info=info)

        run = evaluate_data(dd, built, split, limit, map_samples=maps, on_progress=tick)
    run.settings["weights"] = weights_label
    summ, paths = write_report(run, out)
    _wide().print(rich_table(summ, f"TopoRig eval: {data}, split {split}, identities "
                                   f"{run.settings['identities']}"))
    for f in summ["failures"]:
        console_err.print(f"[yellow]{f['method']} failed on {f['sample']}: {f['error']}")
    console.print(f"wrote {', '.join(str(p) for p in paths[:3])}"
                  + (f" and {len(paths) - 3} error maps in {out / 'maps'}" if len(paths) > 3
                     else ""), highlight=False)


def _eval_reference(refs: list[Path], built: list, out: Path, scale_by: str, semantic: bool,
                    up: str | None, forward: str | None) -> None:
    from rich.table import Table

    from toporig_cli.cli.landmarks import parse_axis
    from toporig_cli.core.files import atomic_write_text
    from toporig_cli.eval.reference import (evaluate_reference, load_reference,
                                            reference_markdown)
    from toporig_cli.eval.report import jsonable, write_error_maps

    up_v, fwd_v = parse_axis(up, "--up"), parse_axis(forward, "--forward")
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for path in refs:
        rig = load_reference(path)
        res = evaluate_reference(rig, built, scale_by=scale_by, up=up_v, forward=fwd_v,
                                 semantic=semantic)
        results.append(res)
        if res.unknown:
            console_err.print(f"[yellow]{path}: unmapped targets: "
                              + ", ".join(f"{n} ({why})" for n, why in res.unknown))
        if res.note:
            console_err.print(f"[yellow]{path}: {res.note}")
        for m, err in res.failures.items():
            console_err.print(f"[yellow]{path}: {m} failed: {err}")
        t = Table(title=f"{path} vs reference targets (mm at {res.scale_by} scale)")
        for h in ("target", "method", "MAE", "Q95", "MAE >1mm", "Q95 >1mm", "gain",
                  "MAE gained", "Q95 gained"):
            t.add_column(h, justify="left" if h in ("target", "method") else "right")
        targets = [r["target"] for r in next(iter(res.per_method.values()), [])]
        for i, name in enumerate(targets):
            if name == "mean":
                t.add_section()
            for m, rows in res.per_method.items():
                x = rows[i]
                t.add_row(name, m, *(f"{x[k]:.3f}" for k in
                                     ("mae_0.01mm", "q95_0.01mm", "mae_1mm", "q95_1mm")),
                          f"{x['gain']:.2f}", f"{x['gain_mae_0.01mm']:.3f}",
                          f"{x['gain_q95_0.01mm']:.3f}")
        _wide().print(t)
        for m, s in res.semantic.items():
            console.print(f"perceptual check {m}: score {s['score']:.2f} "
                          f"({sum(r['pass'] for r in s['rows'])}/{len(s['rows'])})"
                          + ("" if s["face"] else ", no face found"), highlight=False)
        write_error_maps(res.maps, out / "maps")
    doc = {"format": "toporig-eval-reference/1", "references": [
        {"path": r.path, "scale_mm": r.scale_mm, "scale_by": r.scale_by, "note": r.note,
         "unknown": [{"name": n, "reason": why} for n, why in r.unknown],
         "seconds": r.seconds, "failures": r.failures, "per_method": r.per_method,
         "semantic": r.semantic} for r in results]}
    atomic_write_text(out / "reference.json", json.dumps(jsonable(doc), indent=2))
    atomic_write_text(out / "reference.md", reference_markdown(results))
    console.print(f"wrote {out / 'reference.json'}, {out / 'reference.md'}", highlight=False)


def _eval_heads(items: list[str], built: list, out: Path, up: str | None,
                forward: str | None) -> None:
    from rich.markup import escape
    from rich.table import Table

    from toporig_cli.cli.landmarks import parse_axis
    from toporig_cli.cli.rig import expand_inputs
    from toporig_cli.core.files import atomic_write_text
    from toporig_cli.eval.heads import evaluate_heads, heads_markdown, share_percent
    from toporig_cli.eval.report import jsonable

    paths = expand_inputs(items)
    up_v, fwd_v = parse_axis(up, "--up"), parse_axis(forward, "--forward")
    with progress(transient=True) as bar:
        task = bar.add_task("eval", total=None, info="")

        def tick(done: int, total: int, info: str) -> None:
            bar.update(task, completed=done, total=total, info=info)

        run = evaluate_heads(paths, built, up_v, fwd_v, on_progress=tick)
    for h in run.heads:
        if h.error:
            console_err.print(f"[yellow]{escape(h.path)}: not scored: {escape(h.error)}",
                              highlight=False)
        for m, err in h.failures.items():
            console_err.print(f"[yellow]{escape(h.path)}: {m} failed: {escape(err)}",
                              highlight=False)
    t = Table(title=f"TopoRig perceptual check on {len(paths)} unrigged head(s)")
    for col in ("method", "mean score", "passed / checkable", "eye open at full blink",
                "folded/torn", "s / head"):
        t.add_column(col, justify="left" if col == "method" else "right")
    for m, s in run.summary().items():
        t.add_row(m, f"{s['score']:.3f}", f"{s['passed']} / {s['checkable']}",
                  share_percent(s["blink_open"]), share_percent(s["folded_torn"]),
                  f"{s['seconds_per_head']:.2f}")
    _wide().print(t)
    per = Table(title="score per head")
    per.add_column("head")
    for m in run.methods:
        per.add_column(m, justify="right")
    for h in run.heads:
        per.add_row(escape(Path(h.path).name), *(f"{h.reports[m].score:.3f}" if m in h.reports
                                         else "failed" for m in run.methods))
    _wide().print(per)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "heads.json", json.dumps(jsonable(run.to_json()), indent=1) + "\n")
    atomic_write_text(out / "heads.md", heads_markdown(run))
    console.print(f"wrote {out / 'heads.json'}, {out / 'heads.md'}", highlight=False)
