"""Whole ``toporig rig`` on a 100k-face head: seconds, peak memory, per-stage breakdown.

    python benchmarks/bench_rig.py [--model toporig|paper] [--weights W.safetensors]
                                   [--width 128] [--faces 100000] [--threads N]
                                   [--repeat 5] [--out bench_rig.json]

The head is the example identity (``examples/make_example.py``, seed 7: remeshed, warped ICT
identity with eyeballs, never an ICT file) remeshed to ~``--faces`` triangles, cached under
``--work``. Each configuration runs in a fresh child process (load -> landmarks -> network ->
gaze/mouth -> GLB export -> Khronos validator; the default model's ``prior`` stage is a row of
its own; weights load as ``toporig rig`` loads them, so the bundled zero residual runs without
torch), which reports its own peak RSS
(``resource.getrusage(RUSAGE_SELF).ru_maxrss``: torch allocations included, unlike tracemalloc).
Without ``--weights`` the bundled weights of ``--model`` run; without those an untrained paper
network of ``--width`` (the same cost as trained weights of that width). ``--repeat``: runs one
after the other, the median's stages printed (this box's wall times vary by a third from one
minute to the next). Targets (issue 6): <= 15 s, <= 4 GB.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, resource, sys, time
from pathlib import Path
t0 = time.perf_counter()
from toporig_cli.export.rig_run import rig_file
from toporig_cli.model.bundled import load_rigger
from toporig_cli.rig.pipeline import RigOptions
args = json.loads(sys.argv[1])
if args["weights"]:  # as `toporig rig` loads them: a zero residual runs without torch
    net, meta = load_rigger(Path(args["weights"]), "cpu", args["model"])
else:
    from toporig_cli.model.network import NetworkConfig, TopoRigNet
    w = args["width"]
    net, meta = TopoRigNet(NetworkConfig(width=w, global_width=w, cond_width=w)).eval(), {}
threads = None
if "torch" in sys.modules:
    import torch
    from toporig_cli.rig.predict import auto_threads
    torch.set_num_threads(args["threads"] or auto_threads())  # as `toporig rig` does
    threads = torch.get_num_threads()
t_import = time.perf_counter() - t0
run = rig_file(Path(args["head"]), Path(args["out"]), net, RigOptions(model=args["model"]), meta=meta,
               validate=args["validate"])
ru = resource.getrusage(resource.RUSAGE_SELF)
peak = ru.ru_maxrss * 1024
print(json.dumps({"timings": run.timings, "stage_cpu_s": run.info.get("cpu_s", {}),
                  "cpu_s": ru.ru_utime + ru.ru_stime,
                  "import_s": t_import, "peak_rss_bytes": peak,
                  "targets": run.targets, "faces": run.faces, "vertices": run.vertices,
                  "model": run.info.get("model", type(net).__name__),
                  "validator": run.validator, "torch_threads": threads}))
"""


def make_head(path: Path, faces: int) -> None:
    sys.path.insert(0, str(ROOT / "examples"))
    from make_example import make_head as build, write_glb

    v, f, c = build(7, cartoon=False, with_eyes=True, target_vertices=int(faces * 0.505))
    write_glb(path, v, f, c)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="toporig", choices=("toporig", "paper"))
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--width", type=int, default=128, help="untrained width without weights")
    ap.add_argument("--faces", type=int, default=100_000)
    ap.add_argument("--threads", type=int, default=0,
                    help="torch threads (0: as `toporig rig`, predict.auto_threads)")
    ap.add_argument("--no-validate", action="store_true")
    ap.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "toporig_bench")
    ap.add_argument("--repeat", type=int, default=1,
                    help="runs, one after the other (this box is noisy): the stages of the "
                    "median run are printed, every run's total too")
    ap.add_argument("--out", type=Path, default=None, help="also write the results as JSON")
    a = ap.parse_args()
    a.work.mkdir(parents=True, exist_ok=True)
    head = a.work / f"head_{a.faces}.glb"
    if not head.is_file():
        make_head(head, a.faces)
    weights = a.weights
    if weights is None:
        from toporig_cli.model.bundled import bundled_weights

        weights = bundled_weights(a.model) if bundled_weights(a.model).is_file() else None
    args = {"head": str(head), "out": str(a.work / "rigged.glb"),
            "weights": str(weights) if weights else None, "width": a.width,
            "threads": a.threads, "validate": not a.no_validate, "model": a.model}
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
    runs = []
    for _ in range(max(1, a.repeat)):
        p = subprocess.run([sys.executable, "-c", CHILD, json.dumps(args)], capture_output=True,
                           text=True, env=env)
        if p.returncode:
            sys.exit(f"rig failed:\n{p.stderr[-3000:]}")
        runs.append(json.loads(p.stdout.strip().splitlines()[-1]))
    totals = [r["timings"]["total"] for r in runs]
    res = sorted(runs, key=lambda r: r["timings"]["total"])[(len(runs) - 1) // 2]
    res["weights"] = args["weights"] or f"untrained width {a.width}"
    res["runs_total_s"] = totals
    try:
        res["load_average"] = os.getloadavg()
    except OSError:
        pass
    t = res["timings"]
    print(f"head: {res['faces']} faces, {res['vertices']} vertices; weights: {res['weights']} "
          f"({res['model']}); torch threads {res['torch_threads'] or '- (no torch)'}; "
          f"load average {res.get('load_average', ('?',))[0]:.1f}")
    if len(runs) > 1:
        print(f"  {len(runs)} runs: " + ", ".join(f"{x:.2f}" for x in totals)
              + f" s; median {float(np.median(totals)):.2f}, best {min(totals):.2f} s "
              "(the stages below are the median run's)")
    cpu = res.get("stage_cpu_s", {})
    print(f"  {'stage':13s} {'wall':>7s}   {'CPU':>7s}")
    for k, v in t.items():
        if k != "total":
            c = f"{cpu[k]:7.2f} s" if k in cpu else ""
            print(f"  {k:13s} {v:7.2f} s {c}")
    print(f"  {'total':13s} {t['total']:7.2f} s  (+ {res['import_s']:.1f} s imports)  "
          f"[target <= 15 s]")
    print(f"  CPU time      {res['cpu_s']:7.2f} s  (user + system, all threads, imports "
          "included: on a loaded machine, the wall time is what others leave us)")
    print(f"  peak RSS      {res['peak_rss_bytes'] / 2**30:7.2f} GB  [target <= 4 GB]")
    if a.out:
        a.out.write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
