"""``toporig landmarks HEAD -o landmarks.json``: MediaPipe's 478 face landmarks on a head mesh."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from toporig_cli.cli.app import app
from toporig_cli.cli.common import check_output, console, set_verbose
from toporig_cli.errors import InputError, LandmarkError

_AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


def parse_axis(text: str | None, name: str) -> np.ndarray | None:
    """'+Y', '-z', 'x' or '0,1,0' -> (3,) unit vector; None stays None."""
    if text is None:
        return None
    t = text.strip().lower()
    sign = -1.0 if t.startswith("-") else 1.0
    key = t.lstrip("+-")
    if key in _AXES:
        return sign * np.array(_AXES[key])
    try:
        v = np.array([float(x) for x in t.split(",")])
    except ValueError:
        v = np.zeros(0)
    if v.shape != (3,) or not np.isfinite(v).all() or np.linalg.norm(v) == 0:
        raise InputError(f"{name} must be an axis (+X, -Y, z, ...) or 'x,y,z', "
                                 f"got {text!r}")
    return v / np.linalg.norm(v)


@app.command("landmarks")
def landmarks_cli(
    head: Annotated[Path, typer.Argument(help="Head mesh (.obj, .ply, .gltf, .glb).",
                                         dir_okay=False)],
    output: Annotated[Path, typer.Option("-o", "--output", help="Landmarks JSON to write.",
                                         dir_okay=False)],
    preview: Annotated[Path | None, typer.Option(
        help="Also write a PNG of the frontal render with the landmarks drawn.",
        dir_okay=False)] = None,
    up: Annotated[str | None, typer.Option(
        help="The head's up axis (+Y, -Z, 'x,y,z', ...); searched when not given.")] = None,
    forward: Annotated[str | None, typer.Option(
        help="The direction the face looks (+Z, ...); searched when not given.")] = None,
    force: Annotated[bool, typer.Option("--force", help="Overwrite existing outputs.")] = False,
    verbose: Annotated[bool, typer.Option(
        "-v", "--verbose", help="Log every view the search tried; keep them in the JSON "
        "under \"search\".")] = False,
) -> None:
    """Find MediaPipe's 478 face landmarks (iris included) on HEAD and lift them onto its
    surface.

    The head may be in any unit and orientation: candidate views are rendered on the CPU and
    scored by how well their landmarks fit a template face, unless --up/--forward are given.
    The JSON ("toporig-landmarks/1") holds world points (null where not found), face index and
    barycentrics on the welded triangles, confidence, up, forward and head_height; it can be
    edited and passed to `toporig rig --landmarks`.

    When no face is found, the error is one line (exit code 3); the JSON then holds the search
    log instead ("toporig-landmarks-search/1", no points) and the preview shows the six axis
    views, so you can pick --up/--forward.

    Example: toporig landmarks head.glb -o head_landmarks.json --preview head_landmarks.png
    """
    from toporig_cli.core.files import atomic_write_bytes, atomic_write_text
    from toporig_cli.core.weld import weld
    from toporig_cli.io import load_asset
    from toporig_cli.landmarks.pipeline import asset_shading, encode_png
    from toporig_cli.prior.refine import detect_refined
    from toporig_cli.landmarks.report import (landmarks_json_text, preview_image, search_report,
                                              search_sheet)

    set_verbose(verbose)
    up_v, fwd_v = parse_axis(up, "--up"), parse_axis(forward, "--forward")
    check_output(output, force, (head,))
    if preview is not None:
        check_output(preview, force, (head, output))
    asset = load_asset(head)
    welded = weld(asset)
    try:
        detection = detect_refined(asset, welded, up=up_v, forward=fwd_v)
    except LandmarkError as exc:
        atomic_write_text(output, search_report(exc))
        written = [output.name]
        if preview is not None:
            sheet = search_sheet(welded.vertices, welded.faces, **asset_shading(asset, welded))
            atomic_write_bytes(preview, encode_png(sheet))
            written.append(preview.name)
        raise LandmarkError(f"{exc} (details: {', '.join(written)})") from None
    lm = detection.landmarks
    atomic_write_text(output, landmarks_json_text(lm, detection.tried if verbose else None))
    if preview is not None:
        atomic_write_bytes(preview, encode_png(preview_image(detection)))
    fmt = lambda v: "[" + ", ".join(f"{x:+.3f}" for x in v) + "]"
    console.print(f"{head}: {int(lm.valid.sum())}/{len(lm.valid)} landmarks, up {fmt(lm.up)}, "
                  f"forward {fmt(lm.forward)}, head height {lm.head_height:.4g} "
                  f"-> {output}" + (f", {preview}" if preview else ""), highlight=False)
