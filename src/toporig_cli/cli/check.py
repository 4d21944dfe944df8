"""``toporig check RIGGED.glb``: a perceptual self-check of a rig with MediaPipe's blendshape
classifier (no reference rig needed)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from toporig_cli.cli.app import app
from toporig_cli.cli.common import check_output, console, progress

if TYPE_CHECKING:
    from toporig_cli.eval.check import CheckReport

OUT_FILES = ("check.json", "check.md", "check.png")


@app.command("check")
def check_cli(
    rigged: Annotated[Path, typer.Argument(help="A rigged .glb/.gltf (`toporig rig` output).",
                                           dir_okay=False)],
    as_json: Annotated[bool, typer.Option("--json", help="Print the report as JSON instead "
                                          "of a table.")] = False,
    out: Annotated[Path | None, typer.Option(
        help="Also write check.json, check.md and the labelled contact sheet check.png "
             "into this folder (created if missing).", file_okay=False)] = None,
    controls: Annotated[str | None, typer.Option(
        help="Only these targets, comma-separated (names as in the file).")] = None,
    up: Annotated[str | None, typer.Option(help="The head's up axis; searched when not "
                                           "given.")] = None,
    forward: Annotated[str | None, typer.Option(help="The face's direction.")] = None,
    force: Annotated[bool, typer.Option("--force", help="Overwrite the files in --out.")] = False,
) -> None:
    """Render the neutral and every morph target (weight 1) of RIGGED frontally, run
    MediaPipe's blendshape classifier on both and check that each control raises its own
    ARKit category the most: **pass** = not dead (moves at least 0.3% of the face height),
    not swapped (the mirrored category did not rise 0.05 more), and the intended category is
    among the 3 largest rises with a rise of at least 0.05. The score is the share of
    checkable controls that pass; controls the classifier cannot see (tongueOut, cheekPuff,
    cheekSquint, noseSneer) are listed as not checkable.

    Example: toporig check head_rigged.glb --out check/
    """
    from toporig_cli.cli.landmarks import parse_axis
    from toporig_cli.core.files import atomic_write_bytes, atomic_write_text
    from toporig_cli.eval.check import check_markdown, check_rig, check_sheet, load_rig, select
    from toporig_cli.landmarks.pipeline import encode_png

    for name in OUT_FILES if out is not None else ():
        check_output(out / name, force, (rigged,))
    names = [n.strip() for n in controls.split(",") if n.strip()] if controls else None
    with progress(transient=True) as bar:
        task = bar.add_task("detecting the face", total=None, info="")
        rig = load_rig(rigged, parse_axis(up, "--up"), parse_axis(forward, "--forward"))
        bar.update(task, description="checking", total=len(select(rig, names)), completed=0)
        report = check_rig(rig, names,
                           on_target=lambda name: bar.update(task, advance=1, info=name))
    doc = json.dumps(report.to_json(), indent=1) + "\n"
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        json_path, md_path, png_path = (out / name for name in OUT_FILES)
        atomic_write_text(json_path, doc)
        atomic_write_text(md_path, check_markdown(report))
        atomic_write_bytes(png_path, encode_png(check_sheet(rig, report)))
    if as_json:
        typer.echo(doc, nl=False)
        return
    _print_table(report)
    if out is not None:
        console.print(f"wrote {', '.join(str(out / n) for n in OUT_FILES)}", highlight=False)


def _print_table(report: CheckReport) -> None:
    """The report as a rich table plus the score line."""
    from rich.markup import escape
    from rich.table import Table

    from toporig_cli.eval.check import reason

    colour = {"pass": "green", "not checkable": "dim"}
    table = Table(title=f"toporig check {escape(report.file)}")
    for col, just in (("control", "left"), ("category", "left"), ("rise", "right"),
                      ("top-1", "left"), ("result", "left")):
        table.add_column(col, justify=just)
    for r in report.rows:
        top1 = f"{r.top[0][0]} {r.top[0][1]:+.2f}" if r.top else ""
        rise = "" if r.rise is None else f"{r.rise:+.3f}"
        style = colour.get(r.status, "red")
        table.add_row(r.control, r.category or "", rise, top1,
                      f"[{style}]{escape(reason(r))}[/]")
    console.print(table)
    console.print(escape(report.summary()), highlight=False)
