"""``toporig animate RIGGED.glb CAPTURE -o animated.glb``: a performance capture as a glTF
animation (morph-weight channels, head rotation)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from toporig_cli.cli.app import app
from toporig_cli.cli.common import check_output, console


@app.command("animate")
def animate_cli(
    rigged: Annotated[Path, typer.Argument(help="A rigged .glb (from `toporig rig`).",
                                           dir_okay=False)],
    capture: Annotated[Path, typer.Argument(
        help="Live Link Face CSV, or a weights CSV/JSON.", dir_okay=False)],
    output: Annotated[Path, typer.Option("-o", "--output", help="Animated .glb to write.",
                                         dir_okay=False)],
    fps: Annotated[float | None, typer.Option(
        help="Resample to this frame rate (default: keep the capture's own frames).")] = None,
    smooth: Annotated[float, typer.Option(
        help="Gaussian temporal filter, sigma in (output) frames; 0 = off.")] = 0.0,
    timecode_fps: Annotated[float | None, typer.Option(
        help="Live Link Face timecode rate (default: inferred from the frame numbers).")] = None,
    force: Annotated[bool, typer.Option("--force", help="Overwrite OUTPUT.")] = False,
) -> None:
    """Drive RIGGED's morph targets from a facial performance capture; write a GLB animation.

    Columns map to the rig's targets by name (ARKit or ICT; browInnerUp and cheekPuff drive
    both halves). Eye rotation columns (LeftEyeYaw, ...) drive the eyeLook controls; head
    rotation columns (HeadYaw, HeadPitch, HeadRoll, radians) turn a new root node
    `toporig_head` about the neck. The rest of RIGGED is copied unchanged. The animation plays
    in three.js and Blender (glTF import puts it on the shape keys).

    Example: toporig animate head_rigged.glb take01.csv -o head_take01.glb --fps 30 --smooth 1
    """
    from toporig_cli.animate import read_capture, write_animation

    check_output(output, force, (rigged, capture))
    cap = read_capture(capture, timecode_fps=timecode_fps, fps=fps)
    info = write_animation(rigged, cap, output, fps=fps, smooth_sigma=smooth)
    extra = []
    if info["gaze_from_eyes"]:
        extra.append("gaze from eye rotations")
    if info["head"]:
        extra.append("head rotation")
    if cap.ignored:
        extra.append(f"ignored {', '.join(cap.ignored)}")
    console.print(f"wrote {output}: {info['frames']} frames, {info['duration_s']:.2f} s, "
                  f"{info['driven_targets']} targets driven, {info['channels']} channels"
                  + (f" ({'; '.join(extra)})" if extra else ""), highlight=False)
