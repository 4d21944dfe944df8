"""Detection suite: does ``detect_landmarks`` find the face on the heads artists have?

Cases (``detection_cases.py``) are ICT FaceKit PCA identities made into: plain axis-aligned
heads; eyeless sculpts (sockets closed into a dome, no eyeballs); busts with shoulders; heads
with a hair cap or a hat; face masks cut at the ears; caricature and cartoon warps beyond
training; heads decimated to 1.5k-5k faces; untextured grey and textured heads; heads rotated by
15/30/45/60 deg about X, Y and Z in mm, cm and m; unit-scaled heads. Every case has a known
answer: ICT's landmark embedding carried through the warp and the placement.

Every head is searched as the CLI does it (no --up/--forward), shaded as an asset would be,
and its landmarks refined as every command refines them (``prior.refine``).
Printed per class: detection rate (found, the right way up and facing the right way:
``FRAME_DEG``, ``CORRECT_MM``),
landmark error against the answer (median and p90 over all landmarks of the class, mm at a
240 mm head height; ICT is in cm, chin-to-crown 22.3 cm), seconds per head; for the rotated and
unit-scaled classes, the agreement with the axis-aligned detection of the same identity.
Iris points (synthesized by MediaPipe) have no answer and are not scored.

Run (216 heads with the defaults: about 10 min on 2 busy cores):
    nice -n 5 python benchmarks/detection_suite.py --out benchmarks/results/detection_suite
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from detection_cases import CLASSES, Case, CaseMaker

from toporig_cli.errors import LandmarkError
from toporig_cli.landmarks import detect_landmarks_full
from toporig_cli.prior.refine import refine_points

MM = 240.0 / 22.3
"""mm per ICT cm at a 240 mm head height."""
FRAME_DEG = 15.0
CORRECT_MM = 10.0
"""A detection counts when its up and forward are within FRAME_DEG of the answer's and its
median landmark error is under CORRECT_MM (a false face, e.g. on the back of the head or in a
profile, is off by several cm); its precision is what the error columns say."""
EXEMPT = ("cartoon",)
"""Classes allowed to fail (no human proportions)."""
AGREEMENT = ("rotated", "units")


def run_case(case: Case) -> dict:
    """Detect on one case; returns its record (errors in mm, seconds, failure message)."""
    t0 = time.perf_counter()
    try:
        det = detect_landmarks_full(case.vertices, case.faces, **case.shading)
    except LandmarkError as exc:
        return {"name": case.name, "cls": case.cls, "identity": case.identity, "found": False,
                "seconds": time.perf_counter() - t0, "message": str(exc)}
    points = refine_points(case.vertices, case.faces, det.landmarks.points)[0]
    sec = time.perf_counter() - t0
    pts = case.to_ict(points)
    truth = case.to_ict(case.truth)
    ok = np.isfinite(pts).all(1) & np.isfinite(truth).all(1)
    err = np.linalg.norm(pts[ok] - truth[ok], axis=1) * MM
    lm = det.landmarks
    frame_deg = max(_angle(lm.up, case.rotation[:, 1]), _angle(lm.forward, case.rotation[:, 2]))
    return {"name": case.name, "cls": case.cls, "identity": case.identity, "found": True,
            "correct": bool(np.median(err) <= CORRECT_MM and frame_deg <= FRAME_DEG),
            "frame_deg": frame_deg, "seconds": sec, "style": (det.shading or {}).get("style", "headlight"),
            "landmarks": int(det.landmarks.valid.sum()), "median_mm": float(np.median(err)),
            "p90_mm": float(np.percentile(err, 90)), "errors": err,
            "points_cm": pts, "views": getattr(det, "views", len(det.tried))}


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(np.dot(a, b), -1.0, 1.0))))


def plan(per_class: int, rotated: int) -> list[tuple[str, int, int]]:
    """(class, identity seed, index) of every case: the same identities recur across classes,
    so each rotated/unit case has an axis-aligned twin."""
    out = []
    for cls in CLASSES:
        n = rotated if cls == "rotated" else per_class
        for k in range(n):
            ident = 1000 + (k % per_class)
            out.append((cls, ident, k))
    return out


def summarize(records: list[dict]) -> list[dict]:
    """Per-class rows: count, detection rate, error percentiles, seconds, agreement."""
    ref = {r["identity"]: r for r in records if r["cls"] == "axis-aligned" and r["found"]}
    rows = []
    for cls in CLASSES:
        rs = [r for r in records if r["cls"] == cls]
        if not rs:
            continue
        good = [r for r in rs if r["found"] and r["correct"]]
        errs = np.concatenate([r["errors"] for r in good]) if good else np.zeros(0)
        row = {"class": cls, "cases": len(rs), "found": sum(r["found"] for r in rs),
               "detected": len(good), "rate": len(good) / len(rs),
               "median_mm": float(np.median(errs)) if len(errs) else None,
               "p90_mm": float(np.percentile(errs, 90)) if len(errs) else None,
               "seconds": float(np.mean([r["seconds"] for r in rs])),
               "max_seconds": float(max(r["seconds"] for r in rs))}
        if cls in AGREEMENT:
            agree = []
            for r in good:
                twin = ref.get(r["identity"])
                if twin is None:
                    continue
                a, b = r["points_cm"], twin["points_cm"]
                ok = np.isfinite(a).all(1) & np.isfinite(b).all(1)
                agree.append(np.linalg.norm(a[ok] - b[ok], axis=1) * MM)
            if agree:
                pooled = np.concatenate(agree)
                row["agree_median_mm"] = float(np.median(pooled))
                row["agree_p90_mm"] = float(np.percentile(pooled, 90))
                row["agree_worst_case_median_mm"] = float(max(np.median(a) for a in agree))
        rows.append(row)
    return rows


def _fmt(x, spec: str = ".2f") -> str:
    return "-" if x is None else format(x, spec)


def table(rows: list[dict]) -> str:
    lines = ["| class | cases | found | detected | rate | median mm | p90 mm | s/head | max s "
             "| vs axis-aligned median (p90, worst case) mm |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        agree = ("-" if "agree_median_mm" not in r else
                 f"{r['agree_median_mm']:.2f} ({r['agree_p90_mm']:.2f}, "
                 f"{r['agree_worst_case_median_mm']:.2f})")
        lines.append(f"| {r['class']}{' (exempt)' if r['class'] in EXEMPT else ''} "
                     f"| {r['cases']} | {r['found']} | {r['detected']} | {100 * r['rate']:.0f}% "
                     f"| {_fmt(r['median_mm'])} | {_fmt(r['p90_mm'])} | {r['seconds']:.1f} "
                     f"| {r['max_seconds']:.1f} | {agree} |")
    return "\n".join(lines)


def compare(paths: list[str], names: list[str]) -> str:
    """Markdown: per class, detection, median and p90 error and seconds of ``--out`` JSONs
    (one column per run, named ``names``)."""
    runs = [json.loads(Path(p).read_text()) for p in paths]
    rows = [{r["class"]: r for r in run["classes"]} for run in runs]
    cols = ("detected", "median mm", "p90 mm", "s/head")
    lines = ["| class | " + " | ".join(f"{c} {n}" for c in cols for n in names) + " |",
             "|---|" + "---:|" * (len(cols) * len(names))]
    for cls in CLASSES:
        if not all(cls in r for r in rows):
            continue
        rs = [r[cls] for r in rows]
        cells = [f"{r['detected']}/{r['cases']}" for r in rs]
        cells += [_fmt(r["median_mm"]) for r in rs] + [_fmt(r["p90_mm"]) for r in rs]
        cells += [f"{r['seconds']:.1f}" for r in rs]
        lines.append(f"| {cls} | " + " | ".join(cells) + " |")
    longest = [max((len(c.get("message", "")) for c in run["cases"]), default=0)
               for run in runs]
    lines += ["", "Longest failure message: " + ", ".join(
        f"{n} characters {when}" if n else f"no failure {when}"
        for n, when in zip(longest, names))]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ict", default=None, help="ICT FaceKit folder (default: as the CLI finds it)")
    ap.add_argument("--per-class", type=int, default=12, help="cases per class")
    ap.add_argument("--rotated", type=int, default=48,
                    help="rotated cases (3 axes x 4 angles x 2 signs per 24)")
    ap.add_argument("--classes", default=None, help="comma-separated subset of the classes")
    ap.add_argument("--out", default=None, help="write OUT.md and OUT.json")
    ap.add_argument("--label", default="", help="a line saying which code was measured")
    ap.add_argument("--compare", nargs="+", metavar="JSON",
                    help="tabulate --out JSON files (oldest first) instead of running")
    ap.add_argument("--names", default="before,after",
                    help="comma-separated column names of the --compare runs")
    args = ap.parse_args()
    if args.compare:
        names = args.names.split(",")
        if len(names) != len(args.compare):
            ap.error(f"--names gives {len(names)} names for {len(args.compare)} runs")
        print(compare(args.compare, names))
        return
    from toporig_cli.data.anchors import ict_landmark_anchors
    from toporig_cli.data.ict import load_ict

    model = load_ict(args.ict)
    maker = CaseMaker(model, ict_landmark_anchors(model))
    wanted = set(args.classes.split(",")) if args.classes else set(CLASSES)
    if wanted & set(AGREEMENT):
        wanted.add("axis-aligned")
    records = []
    t_all = time.perf_counter()
    for cls, ident, k in plan(args.per_class, args.rotated):
        if cls not in wanted:
            continue
        case = maker.make(cls, ident, np.random.default_rng([ident, k, CLASSES.index(cls)]), k)
        rec = run_case(case)
        records.append(rec)
        status = (f"median {rec['median_mm']:.2f} mm, p90 {rec['p90_mm']:.2f} mm"
                  + f", frame {rec['frame_deg']:.1f} deg, {rec['views']} views"
                  + ("" if rec["correct"] else " WRONG")) if rec["found"] else \
            f"FAILED: {rec['message'][:150]}"
        print(f"{case.name:<44} {rec['seconds']:5.1f} s  {status}", flush=True)
    wall = time.perf_counter() - t_all
    rows = summarize(records)
    text = table(rows)
    print("\n" + text + f"\n\n{len(records)} heads in {wall:.0f} s wall")
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        head = ["# Detection suite (benchmarks/detection_suite.py)", "",
                f"    nice -n 5 python benchmarks/detection_suite.py --per-class "
                f"{args.per_class} --rotated {args.rotated}", ""]
        if args.label:
            head += [args.label, ""]
        fails = [f"- {r['name']}: " + (r["message"] if not r["found"] else
                                       f"wrong: frame off by {r['frame_deg']:.0f} deg, "
                                       f"median {r['median_mm']:.1f} mm")
                 for r in records if not (r["found"] and r["correct"])]
        out.with_suffix(".md").write_text(
            "\n".join(head) + "\n" + text + f"\n\n{len(records)} heads in {wall:.0f} s wall.\n"
            + ("\nNot detected:\n" + "\n".join(fails) + "\n" if fails else ""))
        keep = [{k: v for k, v in r.items() if k not in ("errors", "points_cm")}
                for r in records]
        out.with_suffix(".json").write_text(json.dumps(
            {"label": args.label, "per_class": args.per_class, "rotated": args.rotated,
             "wall_s": wall, "classes": rows, "cases": keep}, indent=1) + "\n")


if __name__ == "__main__":
    main()
