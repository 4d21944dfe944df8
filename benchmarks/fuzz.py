"""Bad-input fuzz of ``toporig rig``: several hundred seeded mutants of the example heads, each
run as the real console command in a fresh process, judged against the contract "exit 0 with
a validator-clean GLB, or exit 2-6 with one error line, no traceback, nothing left behind, the
input's bytes unchanged, no hang over 60 s" (see fuzz_mutants.verdict).

Successful rigs are kept cheap: --no-mouth --no-gaze --controls jawOpen and, for four
mutants in five, the seed's landmarks precomputed (--landmarks), the fifth runs detection.

    nice -n 5 python benchmarks/fuzz.py --n 320 --jobs 2 --out benchmarks/results/fuzz.md
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fuzz_mutants import (CLASSES, EXAMPLES, SEEDS, Mutant, hashes, mutants,  # noqa: E402
                          verdict, write_mutant)

HANG_S = 60
RIG_OPTIONS = ("--no-mouth", "--no-gaze", "--controls", "jawOpen")


def toporig() -> list[str]:
    """The command: this interpreter running the package (an installed or src checkout)."""
    return [sys.executable, "-m", "toporig_cli"]


def seed_landmarks(work: Path) -> dict[str, Path]:
    """Each seed's landmarks JSON, detected once."""
    out = {}
    for seed in SEEDS:
        lm = work / f"{seed}.landmarks.json"
        subprocess.run([*toporig(), "landmarks", str(EXAMPLES / seed), "-o", str(lm)],
                       check=True, capture_output=True, timeout=300)
        out[seed] = lm
    return out


def validator_errors(path: Path) -> int | None:
    """The Khronos validator's error count of an output (None when it is not installed)."""
    from toporig_cli.export.validate import ValidatorMissing, validate_gltf

    try:
        return int(validate_gltf(path).get("issues", {}).get("numErrors", 0))
    except ValidatorMissing:
        return None


def prepare(m: Mutant, work: Path) -> tuple[Mutant, Path, dict[str, str]]:
    """Write the mutant to its folder; (mutant without its bytes, mesh path, input hashes)."""
    mesh = write_mutant(m, work / m.name / "in")
    (work / m.name / "out").mkdir()
    before = hashes(mesh.parent, m.files)
    m.files = dict.fromkeys(m.files, b"")
    return m, mesh, before


def run_one(m: Mutant, mesh: Path, before: dict[str, str], index: int,
            landmarks: dict[str, Path]) -> dict:
    folder = mesh.parent.parent
    out = folder / "out" / "rigged.glb"
    cmd = [*toporig(), "rig", str(mesh), "-o", str(out), *RIG_OPTIONS]
    detect = index % 5 == 0
    if not detect:
        cmd += ["--landmarks", str(landmarks[m.seed])]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=HANG_S,
                              errors="replace")
        code, err = proc.returncode, proc.stderr
    except subprocess.TimeoutExpired as exc:
        code, err = None, (exc.stderr or b"").decode("utf-8", "replace") if isinstance(
            exc.stderr, bytes) else (exc.stderr or "")
    seconds = time.perf_counter() - t0
    verr = validator_errors(out) if code == 0 and out.is_file() else None
    result = {"name": m.name, "class": m.klass, "seed": m.seed, "detect": detect,
              "exit": code, "seconds": round(seconds, 2),
              "verdict": verdict(code, err, mesh, out, before, verr),
              "last_line": ([ln for ln in err.splitlines() if ln.strip()] or [""])[-1][:200]}
    if result["verdict"] in ("ok", "rejected"):
        shutil.rmtree(folder, ignore_errors=True)
    return result


def report(results: list[dict], wall: float, n_jobs: int) -> str:
    """Markdown: counts by class and verdict, wall time, slowest, every failure."""
    by_class: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    for r in results:
        by_class[r["class"]][r["verdict"]] += 1
    verdicts = sorted({r["verdict"] for r in results} | {"ok", "rejected"},
                      key=lambda v: (v not in ("ok", "rejected"), v))
    lines = ["| class | mutants | " + " | ".join(verdicts) + " |",
             "|---|---:|" + "---:|" * len(verdicts)]
    for klass in [c for c in CLASSES if c in by_class]:
        cnt = by_class[klass]
        lines.append(f"| {klass} | {sum(cnt.values())} | "
                     + " | ".join(str(cnt.get(v, 0)) for v in verdicts) + " |")
    total = collections.Counter(r["verdict"] for r in results)
    lines.append(f"| **all** | **{len(results)}** | "
                 + " | ".join(f"**{total.get(v, 0)}**" for v in verdicts) + " |")
    bad = [r for r in results if r["verdict"] not in ("ok", "rejected")]
    slow = max(results, key=lambda r: r["seconds"])
    exits = collections.Counter(r["exit"] for r in results)
    text = [f"{len(results)} mutants, {len(bad)} broke the contract; wall time {wall:.0f} s "
            f"with {n_jobs} parallel runs; slowest {slow['seconds']:.1f} s ({slow['name']}); "
            f"hangs over {HANG_S} s: {total.get('hang', 0)}; inputs changed: "
            f"{total.get('input changed', 0)}.", "",
            "Exit codes: " + ", ".join(f"{k}: {v}" for k, v in sorted(
                exits.items(), key=lambda kv: (kv[0] is None, kv[0] or 0))), "", *lines]
    if bad:
        text += ["", "Failures:", ""] + [f"- {r['name']} ({r['class']}): {r['verdict']}, exit "
                                         f"{r['exit']}: `{r['last_line']}`" for r in bad]
    return "\n".join(text) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=320, help="number of mutants")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=2, help="mutants run in parallel")
    ap.add_argument("--out", type=Path, help="write the markdown summary here (+ .json)")
    ap.add_argument("--keep", type=Path, help="work folder to keep (failures stay in it)")
    args = ap.parse_args()
    work = args.keep or Path(tempfile.mkdtemp(prefix="toporig-fuzz-"))
    work.mkdir(parents=True, exist_ok=True)
    from toporig_cli.export.validate import find_validator

    find_validator()  # the contract needs the validator: fail here, not per mutant
    t0 = time.perf_counter()
    landmarks = seed_landmarks(work)
    jobs = [prepare(m, work) for m in mutants(args.n, args.seed)]
    results = []
    with ThreadPoolExecutor(args.jobs) as pool:
        futures = [pool.submit(run_one, m, mesh, before, i, landmarks)
                   for i, (m, mesh, before) in enumerate(jobs)]
        for i, fut in enumerate(futures):
            r = fut.result()
            results.append(r)
            print(f"[{i + 1}/{args.n}] {r['verdict']:>10} exit {r['exit']} {r['seconds']:5.1f}s "
                  f"{r['name']}: {r['last_line'][:90]}", flush=True)
    wall = time.perf_counter() - t0
    md = report(results, wall, args.jobs)
    print(md)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(f"# Bad-input fuzz of `toporig rig`\n\n`{' '.join(sys.argv)}` "
                            f"(seed {args.seed}, {os.cpu_count()} CPUs)\n\n{md}")
        args.out.with_suffix(".json").write_text(json.dumps(results, indent=1))
    if not args.keep:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
