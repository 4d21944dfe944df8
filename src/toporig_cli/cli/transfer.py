"""``toporig transfer HEAD -o rigged.glb --ict PATH``: the classical ICT fit-and-transfer rig."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from toporig_cli.cli.app import app
from toporig_cli.cli.common import check_output, console


@app.command("transfer")
def transfer_cli(
    head: Annotated[Path, typer.Argument(help="Neutral head mesh (.obj, .ply, .gltf, .glb).",
                                         exists=True, dir_okay=False)],
    output: Annotated[Path, typer.Option("-o", "--output", help="Rigged .glb/.gltf to write.",
                                         dir_okay=False)],
    ict: Annotated[Path | None, typer.Option(
        help="ICT FaceKit: the FaceXModel folder or the folder holding FaceXModel.tar.xz "
             "(default: $TOPORIG_ICT, then the user cache).")] = None,
    landmarks: Annotated[Path | None, typer.Option(
        help="Use these landmarks (toporig-landmarks/1 JSON or 478 x 3 list, world units) "
             "instead of detecting them.", exists=True, dir_okay=False)] = None,
    up: Annotated[str | None, typer.Option(
        help="The head's up axis (+Y, -Z, 'x,y,z'); searched when not given.")] = None,
    forward: Annotated[str | None, typer.Option(
        help="The direction the face looks (+Z, ...); searched when not given.")] = None,
    force: Annotated[bool, typer.Option("--force", help="Overwrite an existing output.")] = False,
) -> None:
    """Rig HEAD with ICT FaceKit's 45 non-gaze expressions the classical way (paper App. A):
    align the ICT template to the head's landmarks, fit it non-rigidly, and carry ICT's
    expression deltas onto HEAD's own vertices as glTF morph targets (ARKit names).

    It needs no trained weights; it is the baseline `toporig eval` compares against and a way
    to build supervision from your own unrigged heads.

    Example: toporig transfer head.obj -o head_rigged.glb --ict ~/FaceXModel
    """
    from toporig_cli import controls
    from toporig_cli.cli.landmarks import parse_axis
    from toporig_cli.core.weld import weld
    from toporig_cli.data.anchors import ict_landmark_anchors
    from toporig_cli.data.ict import load_ict
    from toporig_cli.export.gltf import write_gltf
    from toporig_cli.io import load_asset
    from toporig_cli.landmarks.pipeline import detect_asset_landmarks
    from toporig_cli.landmarks.schema import load_landmarks_file
    from toporig_cli.prior.transfer import fit_and_transfer

    up_v, fwd_v = parse_axis(up, "--up"), parse_axis(forward, "--forward")
    check_output(output, force, (head,) + ((landmarks,) if landmarks else ()))
    model = load_ict(ict)
    asset = load_asset(head)
    welded = weld(asset)
    if landmarks is not None:
        lm = load_landmarks_file(landmarks)[0]
    else:
        lm = detect_asset_landmarks(asset, welded, up=up_v, forward=fwd_v).landmarks
    res = fit_and_transfer(welded.vertices, welded.faces, lm, model, controls.LEARNED,
                           template_anchors=ict_landmark_anchors(model))
    targets = welded.scatter(res.deltas)
    names = [controls.BY_NAME[n].arkit for n in res.names]
    written = write_gltf(asset, targets, names, output, welded=welded)
    t = res.timings
    console.print(f"{head}: {len(names)} morph targets on {len(welded.vertices)} vertices "
                  f"(fit {t['fit']:.1f} s, total {t['total']:.1f} s) -> "
                  f"{', '.join(str(p) for p in written)}", highlight=False)
