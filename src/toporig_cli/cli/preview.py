"""``toporig preview RIGGED.glb [MORE.glb ...] -o sheet.png``: a labelled contact sheet of a rig's
targets; several rigs stack one row block each, for side-by-side comparison."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from toporig_cli.cli.app import app
from toporig_cli.cli.common import check_output, console
from toporig_cli.errors import InputError


@app.command("preview")
def preview_cli(
    rigged: Annotated[list[Path], typer.Argument(
        help="Rigged .glb/.gltf files (`toporig rig` output); several stack one block each.",
        dir_okay=False)],
    output: Annotated[Path, typer.Option("-o", "--output", help="PNG to write.",
                                         dir_okay=False)],
    controls: Annotated[str | None, typer.Option(
        help="Only these targets, comma-separated (ICT or ARKit-style names; each file shows "
             "whichever it has).")] = None,
    heatmap: Annotated[bool, typer.Option(
        "--heatmap", help="Colour by displacement magnitude (per-cell maximum in red).")] = False,
    up: Annotated[str | None, typer.Option(help="The head's up axis; searched when not "
                                           "given.")] = None,
    forward: Annotated[str | None, typer.Option(help="The face's direction.")] = None,
    columns: Annotated[int | None, typer.Option(help="Cells per row (default 8).", min=1,
                                                max=64)] = None,
    cell: Annotated[int | None, typer.Option(help="Cell size in pixels (default 200).", min=64,
                                             max=1024)] = None,
    force: Annotated[bool, typer.Option("--force", help="Overwrite the PNG.")] = False,
) -> None:
    """Render the neutral and every morph target (weight 1) of RIGGED into one labelled PNG
    with the CPU renderer, framed on the face (landmarks are detected for the framing). With
    several rigs (e.g. `toporig rig` and `toporig transfer` of one head) each gets its own
    block, in the order given.

    Example: toporig preview head_rigged.glb -o sheet.png --controls jawOpen,eyeBlink_L

    Compare: toporig preview rigged.glb classical.glb -o compare.png --controls jawOpen
    """
    from toporig_cli.cli.landmarks import parse_axis
    from toporig_cli.core.files import atomic_write_bytes
    from toporig_cli.landmarks.pipeline import encode_png
    from toporig_cli.rig.preview import glb_contact_sheet

    if output.suffix.lower() != ".png":
        raise InputError(f"{output}: the contact sheet is a .png")
    check_output(output, force, tuple(rigged))
    names = _with_aliases([n.strip() for n in controls.split(",") if n.strip()]) \
        if controls else None
    size = {k: v for k, v in (("cell", cell), ("columns", columns)) if v is not None}
    sheets = [glb_contact_sheet(r, names, heatmap, parse_axis(up, "--up"),
                                parse_axis(forward, "--forward"), **size) for r in rigged]
    width = max(s.shape[1] for s in sheets)
    sheet = np.concatenate([np.pad(s, ((0, 0), (0, width - s.shape[1]), (0, 0)))
                            for s in sheets])
    atomic_write_bytes(output, encode_png(sheet))
    console.print(f"{', '.join(map(str, rigged))} -> {output} ({sheet.shape[1]}x"
                  f"{sheet.shape[0]})", highlight=False)


def _with_aliases(names: list[str]) -> list[str]:
    """Requested target names plus their ICT <-> ARKit-style spellings (``toporig rig`` writes
    ICT names by default, ``toporig transfer`` ARKit-style ones), so one list fits both."""
    from toporig_cli.controls import BY_NAME

    by_arkit = {c.arkit: n for n, c in BY_NAME.items()}
    extra = [BY_NAME[n].arkit for n in names if n in BY_NAME]
    extra += [by_arkit[n] for n in names if n in by_arkit]
    return list(dict.fromkeys(names + extra))
