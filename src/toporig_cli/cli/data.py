"""``toporig data build``, ``coarsen`` and ``template``: training data and the prior's template from
ICT FaceKit."""

from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import Annotated

import typer

from toporig_cli.cli.app import app
from toporig_cli.cli.common import console, progress
from toporig_cli.errors import InputError

data_app = typer.Typer(no_args_is_help=True, help="Training data from ICT FaceKit.")
app.add_typer(data_app, name="data")


@data_app.command("build")
def build_cmd(
    out: Annotated[Path, typer.Option(
        "--out", "-o", help="Data directory to write (resumed if it exists).")],
    ict: Annotated[str | None, typer.Option(
        "--ict", help="FaceXModel folder or the folder holding FaceXModel.tar.xz "
        "(default: $TOPORIG_ICT, then the user cache).")] = None,
    identities: Annotated[int, typer.Option(
        "--identities", "-n", min=1, help="Number of identities.")] = 100,
    seed: Annotated[int, typer.Option(
        "--seed", help="Random seed (samples are deterministic per seed and identity).")] = 0,
    jobs: Annotated[int, typer.Option("--jobs", "-j", min=1, help="Worker processes.")] = 1,
    transfer_per_identity: Annotated[int, typer.Option(
        "--transfer-per-identity", min=0,
        help="Remeshed (topology-diverse) samples per identity.")] = 1,
    time_limit: Annotated[float | None, typer.Option(
        "--time-limit", min=0.0, help="Minutes after which no new identity starts (the "
        "manifest covers what finished).")] = None,
    transfer_error_identities: Annotated[int, typer.Option(
        "--transfer-error-identities", min=0, help="Identities for the transfer-error "
        "measurement written to DIR/transfer_error.md (0: skip).")] = 2,
    no_landmarks: Annotated[bool, typer.Option(
        "--no-landmarks", help="Skip the detector; use the ICT template embedding for every "
        "sample.")] = False,
) -> None:
    """Build ICT-topology and remeshed-transferred samples with landmarks.

    Example: toporig data build --ict ../shared/ict-facekit --out data_cache/d1 -n 400 -j 2
    """
    from toporig_cli.data.build import BuildSettings, build_dataset

    settings = BuildSettings(identities=identities, seed=seed,
                             transfer_per_identity=transfer_per_identity,
                             landmarks=not no_landmarks,
                             transfer_error_identities=transfer_error_identities)
    interactive = sys.stderr.isatty()
    if not interactive:
        logging.basicConfig(level=logging.WARNING, stream=sys.stderr,
                            format="%(asctime)s %(levelname)s %(message)s")
    with progress() as bar:
        task = bar.add_task("building", total=identities, info="")

        def on_progress(done: int, total: int, info: str) -> None:
            bar.update(task, completed=done, info=info)
            if not interactive and (done % 5 == 0 or done == total):
                print(f"{done}/{total} identities ({info})", file=sys.stderr, flush=True)

        manifest = build_dataset(ict, out, settings, jobs=jobs, on_progress=on_progress,
                                 time_limit=None if time_limit is None else 60.0 * time_limit)
    c = manifest["counts"]
    console.print(f"{out}: {c['identities']} identities, {c['samples']} samples "
                  f"({c['ict']} ict, {c['transfer']} transfer), {c['bytes'] / 1e6:.1f} MB, "
                  f"{c['failed_identities']} failed, {c['landmark_fallback']} landmark fallbacks")


@data_app.command("coarsen")
def coarsen_cmd(
    src: Annotated[Path, typer.Argument(help="Data directory made by `toporig data build`.",
                                        exists=True, file_okay=False)],
    out: Annotated[Path, typer.Option("--out", "-o", help="Coarse copy to write (resumed if "
                                                          "it exists).")],
    lo: Annotated[int, typer.Option(help="Smallest vertex budget.", min=200)] = 2000,
    hi: Annotated[int, typer.Option(help="Largest vertex budget.", min=200)] = 5000,
    seed: Annotated[int, typer.Option(help="Seed of the per-sample vertex budgets.")] = 0,
) -> None:
    """Coarse copy of a data set (2k-5k vertices a mesh) so a CPU trains on many AU queries per
    step; the shipped weights were trained this way.

    Example: toporig data coarsen data_cache/d1 --out data_cache/d1_lo
    """
    from toporig_cli.data.coarsen import coarsen_dataset

    if out.resolve() == src.resolve():
        raise InputError(f"{out}: the coarse copy must not overwrite its source")
    with progress() as bar:
        task = bar.add_task("coarsening", total=None, info="")
        manifest = coarsen_dataset(src, out, lo=lo, hi=hi, seed=seed,
                                   on_progress=lambda done, total: bar.update(
                                       task, completed=done, total=total))
    console.print(f"{out}: {len(manifest['samples'])} coarse samples")


@data_app.command("template")
def template_cmd(
    out: Annotated[Path, typer.Option("--out", "-o", help="Template file to write "
                                                          "(.safetensors).")],
    ict: Annotated[str | None, typer.Option(
        help="ICT FaceKit folder or archive (default: $TOPORIG_ICT, then ../shared/ict-facekit)."
    )] = None,
    vertices: Annotated[int, typer.Option(help="Remeshed vertex budget.", min=2000)] = 30_000,
    seed: Annotated[int, typer.Option(help="Seed of the template's identity.")] = 0,
    force: Annotated[bool, typer.Option("--force", help="Overwrite an existing file.")] = False,
) -> None:
    """Rebuild the prior's template (the rigged head ``toporig rig`` carries expressions from):
    a reshaped, remeshed ICT identity with its 53 expressions carried exactly. The package
    ships one in weights/template.safetensors.

    Example: toporig data template --ict ../shared/ict-facekit -o template.safetensors
    """
    from toporig_cli.cli.common import check_output
    from toporig_cli.data.ict import load_ict
    from toporig_cli.data.template import build_template

    check_output(out, force, ())
    template = build_template(load_ict(ict), vertices=vertices, seed=seed)
    template.save(out)
    console.print(f"{out}: {template.name}, {len(template.faces)} triangles")
