"""``toporig preview RIGGED.glb -o sheet.png``: a labelled contact sheet of a rig's targets."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from toporig_cli.cli.app import app
from toporig_cli.cli.common import check_output, console
from toporig_cli.errors import InputError


@app.command("preview")
def preview_cli(
    rigged: Annotated[Path, typer.Argument(help="A rigged .glb/.gltf (`toporig rig` output).",
                                           dir_okay=False)],
    output: Annotated[Path, typer.Option("-o", "--output", help="PNG to write.",
                                         dir_okay=False)],
    controls: Annotated[str | None, typer.Option(
        help="Only these targets, comma-separated (names as in the file).")] = None,
    heatmap: Annotated[bool, typer.Option(
        "--heatmap", help="Colour by displacement magnitude (per-cell maximum in red).")] = False,
    up: Annotated[str | None, typer.Option(help="The head's up axis; searched when not "
                                           "given.")] = None,
    forward: Annotated[str | None, typer.Option(help="The face's direction.")] = None,
    force: Annotated[bool, typer.Option("--force", help="Overwrite the PNG.")] = False,
) -> None:
    """Render the neutral and every morph target (weight 1) of RIGGED into one labelled PNG
    with the CPU renderer, framed on the face (landmarks are detected for the framing).

    Example: toporig preview head_rigged.glb -o sheet.png --controls jawOpen,eyeBlink_L
    """
    from toporig_cli.cli.landmarks import parse_axis
    from toporig_cli.core.files import atomic_write_bytes
    from toporig_cli.landmarks.pipeline import encode_png
    from toporig_cli.rig.preview import glb_contact_sheet

    if output.suffix.lower() != ".png":
        raise InputError(f"{output}: the contact sheet is a .png")
    check_output(output, force, (rigged,))
    names = [n.strip() for n in controls.split(",") if n.strip()] if controls else None
    sheet = glb_contact_sheet(rigged, names, heatmap, parse_axis(up, "--up"),
                              parse_axis(forward, "--forward"))
    atomic_write_bytes(output, encode_png(sheet))
    console.print(f"{rigged} -> {output} ({sheet.shape[1]}x{sheet.shape[0]})", highlight=False)
