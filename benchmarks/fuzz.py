"""Bad-input fuzz of ``toporig rig``: several hundred seeded mutants of the example heads, each
run in a process of its own, judged against the contract "exit 0 with a validator-clean GLB, or
exit 2-6 with one error line, no traceback, nothing left behind, the input's bytes unchanged,
no hang over 60 s" (see fuzz_mutants.verdict).

Each mutant's process is forked from this one after the package (torch included) is imported,
and runs the console script's ``main()`` with its stdout/stderr on files: the command itself,
without the 2 s of imports per mutant (``--exec`` starts a fresh interpreter instead).
Successful rigs are kept cheap: --no-mouth --no-gaze --controls jawOpen and, for four
mutants in five, the seed's landmarks precomputed (--landmarks); the fifth runs detection.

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
import signal
import tempfile
import time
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
        subprocess.run([*toporig(), "landmarks", str(EXAMPLES / seed), "-o", str(lm),
                        "--force"],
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
    (work / m.name / "out").mkdir(exist_ok=True)
    before = hashes(mesh.parent, m.files)
    m.files = dict.fromkeys(m.files, b"")
    return m, mesh, before


def _child(argv: list[str], err_path: Path) -> None:
    """In the forked process: run ``toporig ARGV`` with stderr on ``err_path``; never return."""
    code = 1
    try:
        err = os.open(err_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(os.open(os.devnull, os.O_WRONLY), 1)
        os.dup2(err, 2)
        sys.argv = ["toporig", *argv]
        from toporig_cli.cli.app import main

        try:
            main()
            code = 0
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except BaseException:  # noqa: BLE001 - what would escape the console script
        import traceback

        traceback.print_exc()
    finally:
        sys.stderr.flush()
        os._exit(code)


class Run:
    """One mutant's process: started by ``start``, finished when ``poll`` returns a result."""

    def __init__(self, m: Mutant, mesh: Path, before: dict[str, str], index: int,
                 landmarks: dict[str, Path], fresh: bool) -> None:
        self.m, self.mesh, self.before, self.fresh = m, mesh, before, fresh
        self.folder = mesh.parent.parent
        self.out = self.folder / "out" / "rigged.glb"
        self.err_path = self.folder / "stderr.txt"
        self.detect = index % 5 == 0
        self.argv = ["rig", str(mesh), "-o", str(self.out), *RIG_OPTIONS]
        if not self.detect:
            self.argv += ["--landmarks", str(landmarks[m.seed])]

    def start(self) -> None:
        self.t0 = time.perf_counter()
        if self.fresh:
            with open(self.err_path, "w") as err:
                self.proc = subprocess.Popen([*toporig(), *self.argv], stdout=subprocess.DEVNULL,
                                             stderr=err)
            self.pid = self.proc.pid
            return
        sys.stdout.flush()
        sys.stderr.flush()
        self.pid = os.fork()
        if self.pid == 0:
            _child(self.argv, self.err_path)

    def poll(self) -> dict | None:
        pid, status = os.waitpid(self.pid, os.WNOHANG)
        seconds = time.perf_counter() - self.t0
        if pid:
            code: int | None = os.waitstatus_to_exitcode(status)
        elif seconds > HANG_S:
            os.kill(self.pid, signal.SIGKILL)
            os.waitpid(self.pid, 0)
            code = None
        else:
            return None
        if self.fresh:
            self.proc.returncode = code  # reaped here, not by Popen
        err = self.err_path.read_text(errors="replace")
        verr = validator_errors(self.out) if code == 0 and self.out.is_file() else None
        result = {"name": self.m.name, "class": self.m.klass, "seed": self.m.seed,
                  "detect": self.detect, "exit": code, "seconds": round(seconds, 2),
                  "verdict": verdict(code, err, self.mesh, self.out, self.before, verr),
                  "last_line": ([ln for ln in err.splitlines() if ln.strip()] or [""])[-1][:200]}
        if result["verdict"] in ("ok", "rejected"):
            shutil.rmtree(self.folder, ignore_errors=True)
        else:  # kept for a look, stderr beside the input (the verdict has looked already)
            self.err_path.rename(self.folder / "stderr.log")
        return result


def run_all(runs: list[Run], jobs: int) -> list[dict]:
    """Keep ``jobs`` mutant processes going (a single-threaded loop, so forking is safe)."""
    todo, running, done = list(runs), [], []
    while todo or running:
        while todo and len(running) < jobs:
            run = todo.pop(0)
            run.start()
            running.append(run)
        for run in list(running):
            r = run.poll()
            if r is not None:
                running.remove(run)
                done.append(r)
                print(f"[{len(done)}/{len(runs)}] {r['verdict']:>10} exit {r['exit']} "
                      f"{r['seconds']:5.1f}s {r['name']}: {r['last_line'][:90]}", flush=True)
        time.sleep(0.01)
    order = {run.m.name: i for i, run in enumerate(runs)}
    return sorted(done, key=lambda r: order[r["name"]])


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
    ap.add_argument("--exec", action="store_true",
                    help="start a fresh interpreter per mutant instead of forking")
    args = ap.parse_args()
    work = args.keep or Path(tempfile.mkdtemp(prefix="toporig-fuzz-"))
    work.mkdir(parents=True, exist_ok=True)
    from toporig_cli.export.validate import find_validator

    find_validator()  # the contract needs the validator: fail here, not per mutant
    t0 = time.perf_counter()
    landmarks = seed_landmarks(work)
    if not args.exec:  # what every mutant's process would import first
        import toporig_cli.cli.app  # noqa: F401
        import toporig_cli.io.gltf  # noqa: F401
        import toporig_cli.io.obj  # noqa: F401
        import toporig_cli.io.ply  # noqa: F401
        import toporig_cli.rig.pipeline  # noqa: F401
    runs = [Run(*prepare(m, work), i, landmarks, args.exec)
            for i, m in enumerate(mutants(args.n, args.seed))]
    results = run_all(runs, args.jobs)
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
