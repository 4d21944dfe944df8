"""``toporig rig HEAD... -o OUT.glb``: 45 learned blendshapes + rigid gaze + inner mouth."""

from __future__ import annotations

import glob
import os
import re
from dataclasses import replace
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape

from toporig_cli.cli.app import app
from toporig_cli.cli.common import check_output, console, console_err, set_verbose, worker_signals
from toporig_cli.errors import InputError, ToporigError, batch_error

OUT_SUFFIX = "_rigged.glb"


def expand_inputs(items: list[str]) -> list[Path]:
    """Files, folders (their mesh files, sorted) and globs -> unique paths, in order. A path
    that does not exist and is no glob stays, so the rig reports it."""
    from toporig_cli.io import SUFFIXES

    out: list[Path] = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            out += sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() in SUFFIXES)
        elif not p.exists() and any(ch in item for ch in "*?["):
            matches = sorted(Path(m) for m in glob.glob(item, recursive=True))
            if not matches:
                raise InputError(f"{item}: no files match")
            out += [m for m in matches if m.is_file()]
        else:
            out.append(p)
    seen, unique = set(), []
    for p in out:
        key = str(p.resolve()) if p.exists() else str(p)
        if key not in seen:
            seen.add(key)
            unique.append(p)
    if not unique:
        raise InputError("no input meshes found")
    return unique


def control_list(spec: str) -> tuple[str, ...]:
    """``--controls``: ICT or ARKit names; the ARKit sums (browInnerUp, cheekPuff) stand for
    both their ICT sources, and tongueOut is kept as is (made from the inserted tongue)."""
    from toporig_cli.controls import ICT_NAMES, parse_controls

    tokens = [t.strip() for t in spec.split(",") if t.strip()]
    extra: list[str] = []
    plain = []
    for t in tokens:
        key = t.replace(" ", "").lower()
        if key in ("browinnerup", "cheekpuff"):
            base = "browInnerUp" if key == "browinnerup" else "cheekPuff"
            extra += [base + "_L", base + "_R"]
        elif key == "tongueout":
            extra.append("tongueOut")
        else:
            plain.append(t)
    ict = parse_controls(",".join(plain), default=()) if plain else ()
    keep = set(ict) | set(extra)
    return tuple(n for n in ICT_NAMES if n in keep) + (("tongueOut",) if "tongueOut" in keep
                                                       else ())


_WORKER: dict = {}


def load_net(weights: Path | None, device: str, model: str = "toporig",
             threads: int | None = None):
    """``model.bundled.load_rigger`` with a clear message when the bundled weights are not
    installed; a network (not ``PriorOnly``) gets ``threads`` torch threads (default
    ``rig.predict.auto_threads``). Without a network, torch is never imported."""
    from toporig_cli.errors import WeightsError
    from toporig_cli.model.bundled import bundled_weights, load_rigger

    if weights is None and not bundled_weights(model).is_file():
        raise WeightsError(f"the bundled weights are not installed ({bundled_weights(model)}); "
                           "pass --weights FILE.safetensors")
    net, meta = load_rigger(weights, device, model)
    _torch_threads(net, threads)
    return net, meta


def _torch_threads(net, threads: int | None) -> None:
    """Torch's CPU threads for ``net``, when it is a network."""
    from toporig_cli.model.bundled import PriorOnly

    if isinstance(net, PriorOnly):
        return
    import torch

    from toporig_cli.rig.predict import auto_threads

    torch.set_num_threads(max(1, threads) if threads is not None else auto_threads())


def _init_worker(weights: str | None, device: str, threads: int, verbose: bool = False,
                 model: str = "toporig") -> None:
    worker_signals()
    set_verbose(verbose)
    _WORKER["net"], _WORKER["meta"] = load_net(Path(weights) if weights else None, device,
                                               model, threads)


def outputs_of(out: Path, preview: Path | None) -> tuple[Path, ...]:
    """Every file one rig may write: the glTF (+ its .bin) and the contact sheet."""
    files = (out, out.with_suffix(".bin")) if out.suffix.lower() == ".gltf" else (out,)
    return files + ((preview,) if preview is not None else ())


def rig_checked(src: Path, out: Path, net, opts, *, meta: dict, preview: Path | None,
                heatmap: bool):
    """``rig_file`` whose outputs are all deleted when it fails, is interrupted, or writes a
    file the validator finds errors in (ExportError, exit 4: a bug of ours; InputError, exit 2,
    when the input fails with the same errors)."""
    from toporig_cli.core.files import provisional
    from toporig_cli.export.validate import reject_output
    from toporig_cli.export.rig_run import rig_file

    with provisional(*outputs_of(out, preview)):
        run = rig_file(src, out, net, opts, meta=meta, preview=preview, heatmap=heatmap)
        if run.validator is not None and run.validator["errors"]:
            raise reject_output([*run.files, *([preview] if preview else [])], src)
    return run


def _run_one(job: tuple) -> dict:
    """Rig one file in a worker; never raises (the batch goes on)."""
    src, out, opts, preview, heatmap = job
    try:
        run = rig_checked(Path(src), Path(out), _WORKER["net"], opts, meta=_WORKER["meta"],
                          preview=Path(preview) if preview else None, heatmap=heatmap)
        return {"input": src, "output": out, "ok": True, "targets": run.targets,
                "error": None, "faces": run.faces, "seconds": run.timings.get("total", 0.0),
                "errors": None if run.validator is None else run.validator["errors"],
                "info": run.info, "timings": run.timings}
    except Exception as exc:  # noqa: BLE001 - one broken asset must not stop the batch
        return {"input": src, "output": out, "ok": False, "error": batch_error(exc)}


@app.command("rig")
def rig_cli(
    inputs: Annotated[list[str], typer.Argument(
        help="Head meshes (.obj, .ply, .gltf, .glb), folders or globs.", show_default=False)],
    output: Annotated[Path | None, typer.Option(
        "-o", "--output", help="Output .glb/.gltf (one input).", dir_okay=False)] = None,
    out_dir: Annotated[Path | None, typer.Option(
        "--out-dir", help=f"Output folder for a batch: `STEM{OUT_SUFFIX}` per input "
        f"(`STEM_EXT{OUT_SUFFIX}` when stems repeat).",
        file_okay=False)] = None,
    weights: Annotated[Path | None, typer.Option(
        help="Weights (.safetensors + .json sidecar); default: the bundled weights of --model.",
        dir_okay=False)] = None,
    model: Annotated[str, typer.Option(
        help="toporig: ICT's expressions carried onto your vertices by the correspondence "
             "prior, corrected by the trained network; paper: the paper's network alone "
             "(reproduction).")] = "toporig",
    landmarks: Annotated[Path | None, typer.Option(
        help="Landmarks JSON (toporig-landmarks/1 or a 478x3 list) instead of detection.",
        dir_okay=False)] = None,
    names: Annotated[str, typer.Option(
        help="Target names: ict (53, ICT order) or arkit (Apple's 52).")] = "ict",
    no_gaze: Annotated[bool, typer.Option("--no-gaze", help="No eyeLook targets.")] = False,
    gaze: Annotated[str, typer.Option(
        "--gaze", help="follow: the eyeLook targets turn the eyeballs and the lids ride along "
        "(ICT's eyeLook skin motion, scaled to --gaze-max-deg); rigid: eyeballs only, for rigs "
        "that drive their own lids.")] = "follow",
    no_mouth: Annotated[bool, typer.Option(
        "--no-mouth", help="Do not insert an inner mouth.")] = False,
    replace_mouth: Annotated[bool, typer.Option(
        "--replace-mouth", help="Insert our inner mouth even when the head has one (the "
        "head's own stays, jaw-coupled).")] = False,
    controls: Annotated[str | None, typer.Option(
        help="Only these controls, comma-separated (ICT or ARKit names).")] = None,
    gaze_max_deg: Annotated[str | None, typer.Option(
        "--gaze-max-deg", help="Max eye rotation: '30' or 'up=25,down=30,in=30,out=35' "
        "(the defaults).")] = None,
    preview: Annotated[Path | None, typer.Option(
        help="Also write a contact-sheet PNG (a folder for a batch).")] = None,
    heatmap: Annotated[bool, typer.Option(
        "--heatmap", help="Colour the contact sheet by displacement magnitude.")] = False,
    up: Annotated[str | None, typer.Option(
        help="The head's up axis (+Y, -Z, 'x,y,z', ...); searched when not given.")] = None,
    forward: Annotated[str | None, typer.Option(
        help="The direction the face looks (+Z, ...); searched when not given.")] = None,
    device: Annotated[str, typer.Option(help="cpu or cuda.")] = "cpu",
    force: Annotated[bool, typer.Option("--force", help="Overwrite existing outputs.")] = False,
    jobs: Annotated[int, typer.Option(help="Parallel processes for a batch.", min=1)] = 1,
    verbose: Annotated[bool, typer.Option(
        "-v", "--verbose", help="Log details: every validator error, numpy warnings.")] = False,
) -> None:
    """Rig each input head: 45 learned FACS blendshapes, 8 rigid gaze targets and an inner mouth with
    rigid teeth, written as glTF morph targets (mesh.extras.targetNames).

    The input's vertices, triangles, UVs and materials are kept byte-identical; inserted
    eyeballs and the inner mouth are separate meshes with the same targets. Several inputs,
    folders or globs make a batch (with --out-dir); a failing asset does not stop it, a
    summary table ends it, and the exit code is 1 if any failed.

    Example: toporig rig examples/head.glb -o head_rigged.glb --preview head_preview.png
    """
    from toporig_cli.cli.landmarks import parse_axis
    from toporig_cli.rig.gaze import parse_gaze_max_deg
    from toporig_cli.rig.pipeline import RigOptions

    set_verbose(verbose)
    paths = expand_inputs(inputs)
    if names not in ("ict", "arkit"):
        raise InputError(f"--names must be ict or arkit, got {names!r}")
    try:
        wanted = control_list(controls) if controls else None
        limits = parse_gaze_max_deg(gaze_max_deg)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    dev = device
    if device != "cpu":  # cpu needs no torch (rig.predict imports it)
        from toporig_cli.rig.predict import resolve_device

        dev = resolve_device(device)
    if (output is None) == (out_dir is None):
        raise InputError("give exactly one of -o/--output (one input) or --out-dir (batch)")
    if output is not None and len(paths) > 1:
        raise InputError(f"-o takes one input, got {len(paths)}; use --out-dir for a batch")
    if landmarks is not None and len(paths) > 1:
        raise InputError("--landmarks belongs to one head; rig a batch without it")
    if output is not None and output.suffix.lower() not in (".glb", ".gltf"):
        raise InputError(f"{output}: the output must be .glb or .gltf")
    if model not in ("toporig", "paper"):
        raise InputError(f"--model must be toporig or paper, got {model!r}")
    if gaze not in ("follow", "rigid"):
        raise InputError(f"--gaze must be follow or rigid, got {gaze!r}")
    opts = RigOptions(model=model, gaze_mode=gaze, names=names, gaze=not no_gaze, mouth=not no_mouth,
                      replace_mouth=replace_mouth, controls=wanted, gaze_max_deg=limits,
                      landmarks_path=landmarks, device=dev, up=parse_axis(up, "--up"),
                      forward=parse_axis(forward, "--forward"))
    if output is not None:
        outs = [output]
    else:
        if not out_dir.exists():
            out_dir.mkdir(parents=True)
        stems = [p.stem for p in paths]
        outs = [out_dir / (f"{p.stem}{OUT_SUFFIX}" if stems.count(p.stem) == 1 else
                           f"{p.stem}_{p.suffix[1:].lower()}{OUT_SUFFIX}") for p in paths]
    previews: list[Path | None] = [None] * len(paths)
    if preview is not None:
        if len(paths) == 1 and preview.suffix.lower() == ".png":
            previews = [preview]
        else:
            preview.mkdir(parents=True, exist_ok=True)
            previews = [preview / f"{o.stem}.png" for o in outs]

    if len(paths) == 1:
        _single(paths[0], outs[0], previews[0], opts, weights, heatmap, force, dev)
        return
    _batch(paths, outs, previews, opts, weights, heatmap, force, dev, jobs, verbose)


def _single(src: Path, out: Path, preview: Path | None, opts, weights: Path | None,
            heatmap: bool, force: bool, dev: str) -> None:
    if not src.exists():
        raise InputError(f"{src}: file not found")
    check_output(out, force, (src,))
    if preview is not None:
        check_output(preview, force, (src, out))
    net, meta = load_net(weights, dev, opts.model)
    run = rig_checked(src, out, net, opts, meta=meta, preview=preview, heatmap=heatmap)
    t = run.timings
    stages = ", ".join(f"{k} {v:.1f}s" for k, v in t.items() if k != "total")
    val = ("" if run.validator is None else
           f", validator {run.validator['errors']} errors")
    eyes = ", ".join(f"{e['side']} {'inserted' if e['inserted'] else 'found'}"
                     + (" (blink turned shut)" if "blink_rebuilt_open" in e else "")
                     for e in run.info.get("eyes", [])) or "none"
    console.print(f"{src} -> {out}: {run.targets} targets, {run.faces} faces, eyes {eyes}, "
                  f"mouth {run.info.get('mouth')}{val}, {t['total']:.1f}s ({stages})"
                  + (f"; preview {preview}" if preview else ""), highlight=False)


def _batch(paths: list[Path], outs: list[Path], previews: list[Path | None], opts,
           weights: Path | None, heatmap: bool, force: bool, dev: str, jobs: int,
           verbose: bool = False) -> None:
    net_meta = load_net(weights, dev, opts.model)  # fail once, early, on missing or broken weights
    results: list[dict] = []
    todo = []
    for src, out, prev in zip(paths, outs, previews):
        try:
            if not src.exists():
                raise InputError(f"{src}: file not found")
            check_output(out, force, (src,))
            if prev is not None:
                check_output(prev, force, (src, out))
            todo.append((str(src), str(out), opts, str(prev) if prev else None, heatmap))
        except ToporigError as exc:
            results.append({"input": str(src), "output": str(out), "ok": False,
                            "error": str(exc)})
    jobs = max(1, min(jobs, len(todo) or 1))
    todo = [(src, out, replace(o, jobs=jobs), *rest) for src, out, o, *rest in todo]
    threads = max(1, (os.cpu_count() or 1) // jobs)
    init = (str(weights) if weights else None, dev, threads, verbose, opts.model)
    if jobs == 1:
        _torch_threads(net_meta[0], threads)
        _WORKER["net"], _WORKER["meta"] = net_meta
        for job in todo:
            res = _run_one(job)
            _report(res)
            results.append(res)
    else:
        results += _pool_run(todo, jobs, init)
    order = {str(p): i for i, p in enumerate(paths)}
    results.sort(key=lambda r: order.get(r["input"], 0))
    console.print(summary_table(results, console.width))
    failed = sum(not r["ok"] for r in results)
    if failed:
        console_err.print(f"[bold red]{failed} of {len(results)} failed[/]", highlight=False)
        raise typer.Exit(code=1)


def _pool_run(todo: list[tuple], jobs: int, init: tuple) -> list[dict]:
    """Run the jobs in ``jobs`` spawned workers. When this process is interrupted, the
    workers are stopped too (each deletes its unfinished outputs); finished outputs stay."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    results = []
    pool = ProcessPoolExecutor(jobs, mp_context=mp.get_context("spawn"),
                               initializer=_init_worker, initargs=init)
    try:
        futures = [pool.submit(_run_one, job) for job in todo]
        for fut in as_completed(futures):
            res = fut.result()
            _report(res)
            results.append(res)
    except BrokenProcessPool:
        _stop_pool(pool)
        raise ToporigError("a rig worker process was killed (signal or out of memory); the "
                           "outputs finished before it are kept") from None
    except BaseException:
        _stop_pool(pool)
        raise
    pool.shutdown()
    return results


def _stop_pool(pool) -> None:
    """Cancel queued jobs, SIGTERM every worker, and SIGKILL those still alive after 10 s.
    Then wait for the pool's manager thread to see them gone and close its wakeup pipe: if it
    is still closing when the interpreter exits, CPython 3.11's exit hook can write to that
    pipe and print "OSError: [Errno 9] Bad file descriptor" after our last line."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    manager = getattr(pool, "_executor_manager_thread", None)
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        if proc.is_alive():
            proc.terminate()
    for proc in procs:
        proc.join(10)
        if proc.is_alive():
            proc.kill()
            proc.join(5)
    if manager is not None:
        manager.join(10)


def summary_table(results: list[dict], width: int):
    """The batch summary: one line per head at ``width`` columns. Inputs and outputs show
    their file names (up to 18 and 20 characters); the status, a success's counts or a failure's
    reason without the path, is cut with an ellipsis to what is left of the line (the full
    reason was printed when the head failed)."""
    from rich.table import Table

    rows = []
    for r in results:
        src, out = Path(r["input"]), Path(r["output"])
        if r["ok"]:
            valid = "" if r["errors"] is None else f", validator {r['errors']} errors"
            status = (f"[green]ok[/]: {r['targets']} targets, {r['faces']} faces, "
                      f"{r['seconds']:.1f} s{valid}")
        else:
            reason = re.sub(rf"^(?:{re.escape(str(src))}|{re.escape(str(out))})(?::(\d+))?: ",
                            lambda m: f"line {m.group(1)}: " if m.group(1) else "", r["error"])
            status = f"[red]failed[/]: {escape(reason)}"
        rows.append((escape(src.name), escape(out.name), status))
    widths = [min(cap, max([len(Path(r[key]).name) for r in results] + [len(key)]))
              for key, cap in (("input", 18), ("output", 20))]
    table = Table(title="toporig rig")
    table.add_column("input", width=widths[0], no_wrap=True, overflow="ellipsis")
    table.add_column("output", width=widths[1], no_wrap=True, overflow="ellipsis")
    table.add_column("status", width=max(20, width - 10 - sum(widths)), no_wrap=True,
                     overflow="ellipsis")  # 10: the borders and padding of three columns
    for row in rows:
        table.add_row(*row)
    return table


def _report(res: dict) -> None:
    """One unwrapped line per finished head, as it finishes (the full reason of a failure)."""
    if res["ok"]:
        console_err.print(f"ok  {escape(res['input'])} -> {escape(res['output'])} "
                          f"({res['seconds']:.1f}s)", highlight=False, soft_wrap=True)
    else:
        error = res["error"] if res["error"].startswith(res["input"]) else \
            f"{res['input']}: {res['error']}"
        console_err.print(f"[red]failed[/] {escape(error)}", highlight=False, soft_wrap=True)
