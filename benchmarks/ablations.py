"""Table 2 ablations at small scale: train one short run per variant with the `toporig train`
flags, score each on the test split with the §4.1 protocol (`toporig eval`'s library), and
write the table.

Variants (the paper's Table 2 rows):

    full            both streams, landmarks, Fourier features, all training identities
    no_landmarks    --no-landmarks          (landmark features zeroed in training and eval)
    no_fourier      --no-fourier
    ict_only        --streams ict
    transfer_only   --streams transfer
    data_25/50/75   --data-fraction 0.25 / 0.5 / 0.75
    stage2          --stage 2 --init <full's weights> (stage 1 + stage 2, same minutes again)

Every variant gets the same width, time budget (--minutes) and seed, so the table compares them
at equal (small) compute; it is not the paper's scale. Usage::

    python benchmarks/ablations.py --data DIR --out benchmarks/results/ablations \
        --minutes 20 --width 64 --limit 4 [--variants full,no_fourier] [--threads 2]
    python benchmarks/ablations.py --data DIR --out /tmp/abl --smoke   # seconds per variant

Writes OUT/ablations.md and OUT/ablations.json (and OUT/runs/<variant>/ from training).
A variant whose run folder already holds weights is not retrained (delete it to redo).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

VARIANTS: dict[str, list[str]] = {
    "full": [],
    "no_landmarks": ["--no-landmarks"],
    "no_fourier": ["--no-fourier"],
    "ict_only": ["--streams", "ict"],
    "transfer_only": ["--streams", "transfer"],
    "data_25": ["--data-fraction", "0.25"],
    "data_50": ["--data-fraction", "0.5"],
    "data_75": ["--data-fraction", "0.75"],
    "stage2": ["--stage", "2", "--init", "{full}", "--image-meshes", "48"],
}
"""Flags per variant; ``{full}`` is the trained ``full`` variant's weights."""


def train_variant(name: str, data: Path, out: Path, args: argparse.Namespace) -> Path:
    """Run `toporig train` for one variant; returns the weights to score (best, else last)."""
    run = out / "runs" / name
    for w in ("best.safetensors", "last.safetensors"):
        if (run / w).is_file():
            return run / w
    cmd = ["toporig", "train", "--data", str(data), "--out", str(run), "--width",
           str(args.width), "--max-minutes", str(args.minutes), "--epochs", str(args.epochs),
           "--seed", str(args.seed), "--val-meshes", str(args.val_meshes),
           "--vertex-budget", str(args.vertex_budget)]
    if "{full}" in VARIANTS[name]:
        full = train_variant("full", data, out, args)
        cmd += [str(full) if a == "{full}" else a for a in VARIANTS[name]]
    else:
        cmd += VARIANTS[name]
    if args.threads:
        cmd += ["--threads", str(args.threads)]
    t0 = time.time()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    print(f"{name}: trained in {time.time() - t0:.0f} s", flush=True)
    for w in ("best.safetensors", "last.safetensors"):
        if (run / w).is_file():
            return run / w
    raise RuntimeError(f"{run}: training wrote no weights")


def score(weights: Path, data, split: str, limit: int | None) -> dict:
    from toporig_cli.eval.baselines import TopoRigMethod, ZeroMethod
    from toporig_cli.eval.protocol import evaluate_data, summary

    m = TopoRigMethod(weights)
    run = evaluate_data(data, [m, ZeroMethod()], split, limit, map_samples=0)
    s = summary(run)
    return {"toporig": s["methods"]["toporig"], "zero": s["methods"]["zero"],
            "seconds_per_head": s["seconds_per_head"]["toporig"],
            "identities": run.settings["identities"], "weights": str(weights),
            "train": json.loads(weights.with_suffix(".json").read_text()).get("val", {})}


def blink(val: dict) -> str:
    c = val.get("blink_closure")
    return "-" if not c else f"{c['model']:.2f} / {c['reference']:.2f}"


def table(rows: dict[str, dict], settings: dict) -> str:
    def f(x):
        return "-" if x is None or x != x else f"{x:.3f}"

    lines = ["# Ablations (Table 2), small scale", "",
             f"Scale: width {settings['width']}, {settings['minutes']} min of training per "
             f"variant (max {settings['epochs']} epochs), seed {settings['seed']}, on "
             f"`{settings['data']}`; scored on split `{settings['split']}`, identities "
             f"{settings['identities']}. Errors in mm at 240 mm head height (extent along up), "
             "mask > 0.01 mm; '/0' = fraction of zero displacement's; '>1' = mask > 1 mm; "
             "'blink' = fraction of the 3D lid gap the blinks close on the validation meshes "
             "(model / reference).", "",
             "| variant | ICT MAE | ICT Q95 | transfer MAE | transfer Q95 | all MAE/0 | "
             "all Q95/0 | all MAE >1 | all MAE/0 >1 | blink |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in rows.items():
        t = r["toporig"]
        a, b = t["all"]["mask_0.01mm"], t["all"]["mask_1mm"]
        lines.append(f"| {name} | {f(t['ict']['mask_0.01mm']['mae_mm'])} | "
                     f"{f(t['ict']['mask_0.01mm']['q95_mm'])} | "
                     f"{f(t['transfer']['mask_0.01mm']['mae_mm'])} | "
                     f"{f(t['transfer']['mask_0.01mm']['q95_mm'])} | {f(a['mae_frac'])} | "
                     f"{f(a['q95_frac'])} | {f(b['mae_mm'])} | {f(b['mae_frac'])} | "
                     f"{blink(r['train'])} |")
    z = next(iter(rows.values()))["zero"] if rows else None
    if z:
        lines.append(f"| zero displacement | {f(z['ict']['mask_0.01mm']['mae_mm'])} | "
                     f"{f(z['ict']['mask_0.01mm']['q95_mm'])} | "
                     f"{f(z['transfer']['mask_0.01mm']['mae_mm'])} | "
                     f"{f(z['transfer']['mask_0.01mm']['q95_mm'])} | 1.000 | 1.000 | "
                     f"{f(z['all']['mask_1mm']['mae_mm'])} | 1.000 | 0 |")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--minutes", type=float, default=20.0)
    ap.add_argument("--epochs", type=int, default=50)
    ap.add_argument("--width", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--val-meshes", type=int, default=6)
    ap.add_argument("--vertex-budget", type=int, default=48_000)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--split", default="test")
    ap.add_argument("--limit", type=int, default=4, help="test identities scored")
    ap.add_argument("--smoke", action="store_true",
                    help="prove the pipeline: 0.1 min per variant, width 8, 1 identity")
    args = ap.parse_args()
    if args.smoke:
        args.minutes, args.width, args.limit, args.epochs, args.val_meshes = 0.1, 8, 1, 1, 1
    from toporig_cli.core.files import atomic_write_text
    from toporig_cli.data.dataset import DataDir
    from toporig_cli.eval.report import jsonable

    names = [v.strip() for v in args.variants.split(",") if v.strip()]
    bad = [v for v in names if v not in VARIANTS]
    if bad:
        sys.exit(f"unknown variants {bad}; known: {', '.join(VARIANTS)}")
    data = DataDir(args.data)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = {}
    for name in names:
        w = train_variant(name, args.data, args.out, args)
        rows[name] = score(w, data, args.split, args.limit)
        print(f"{name}: all MAE/0 {rows[name]['toporig']['all']['mask_0.01mm']['mae_frac']:.3f}",
              flush=True)
    settings = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    settings["identities"] = next(iter(rows.values()))["identities"] if rows else []
    atomic_write_text(args.out / "ablations.json", json.dumps(
        jsonable({"settings": settings, "variants": rows}), indent=2))
    atomic_write_text(args.out / "ablations.md", table(rows, settings))
    print(table(rows, settings))


if __name__ == "__main__":
    main()
