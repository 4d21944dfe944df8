"""Landmark pipeline timings on 10k-, 100k- and 1M-face heads, and agreement across rotations.

Heads are the ICT FaceKit neutral (52k triangles) decimated / subdivided with pymeshlab.
Prints, per size: seconds for ``detect_landmarks`` with the orientation given (the training-data
path) and searched (the CLI default), the 512x512 render alone, and peak memory; then the
median landmark disagreement over the 24 axis-aligned rotations of the 10k head (mm at a
240 mm head height; ICT units are cm and its chin-to-crown height is 22.3 cm).

Before/after a change: run it once with ``PYTHONPATH`` on the old ``src`` (e.g. ``git archive
OLD src | tar -x -C /tmp/old``) and once on the new, with ``--out`` each time; ``--compare``
prints both side by side (benchmarks/results/bench_landmarks.md).

Run: python benchmarks/bench_landmarks.py [--ict PATH] [--skip-1m] [--rotations N]
                                          [--out RESULT.json --label NAME] [--compare A B]
"""

from __future__ import annotations

import argparse
import json
import resource
import time
from pathlib import Path

import numpy as np

from toporig_cli.data.ict import fan_triangulate, find_ict, read_obj_polygons, read_obj_vertices
from toporig_cli.landmarks import RayTarget, detect_landmarks, frame_mesh, render

MM = 240.0 / 22.3
"""mm per ICT unit at a 240 mm head height."""
UP, FWD = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])


def resize_mesh(v: np.ndarray, f: np.ndarray, target: int) -> tuple[np.ndarray, np.ndarray]:
    """Midpoint-subdivide until over ``target`` faces, then quadric-decimate to it."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(v, f))
    while ms.current_mesh().face_number() < target:
        ms.meshing_surface_subdivision_midpoint(iterations=1,
                                                threshold=pymeshlab.PercentageValue(0.0))
    if ms.current_mesh().face_number() > target * 1.02:
        ms.meshing_decimation_quadric_edge_collapse(targetfacenum=target, preservenormal=True)
    m = ms.current_mesh()
    return m.vertex_matrix().astype(np.float64), m.face_matrix().astype(np.int64)


def timed(fn, repeat: int = 2) -> tuple[float, object]:
    fn()  # warm-up (detector start, caches)
    best, out = np.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def compare(paths: list[str]) -> str:
    """Markdown table of several ``--out`` results (one column pair per result)."""
    runs = [json.loads(Path(p).read_text()) for p in paths]
    head = "| faces | " + " | ".join(f"{r['label']} known s | {r['label']} search s"
                                      for r in runs) + " |"
    lines = [head, "|---:|" + "---:|---:|" * len(runs)]
    for i, row in enumerate(runs[0]["sizes"]):
        lines.append(f"| {row['faces']} | " + " | ".join(
            f"{r['sizes'][i]['known_s']:.2f} | {r['sizes'][i]['search_s']:.2f}" for r in runs)
            + " |")
    lines.append("")
    lines += [f"- {r['label']}: {r['rotations']['count']} axis-aligned rotations of the "
              f"{r['rotations']['faces']}-face head, median landmark disagreement "
              f"{r['rotations']['median_mm']:.2f} mm (worst rotation "
              f"{r['rotations']['worst_median_mm']:.2f} mm, worst p90 "
              f"{r['rotations']['worst_p90_mm']:.2f} mm)" for r in runs]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ict", default=None)
    ap.add_argument("--skip-1m", action="store_true")
    ap.add_argument("--rotations", type=int, default=24)
    ap.add_argument("--out", default=None, help="write the figures as JSON")
    ap.add_argument("--label", default="this", help="name of the code measured")
    ap.add_argument("--compare", nargs="+", default=None, help="--out files to tabulate")
    args = ap.parse_args()
    if args.compare:
        print(compare(args.compare))
        return
    from scipy.spatial.transform import Rotation

    obj = find_ict(args.ict) / "generic_neutral_mesh.obj"
    v0, f0 = read_obj_vertices(obj), fan_triangulate(read_obj_polygons(obj)[0])[0]
    sizes = [10_000, 100_000] + ([] if args.skip_1m else [1_000_000])
    heads, rows = {}, []
    print(f"{'faces':>9} {'known s':>8} {'search s':>9} {'render s':>9} {'peak MiB':>9}")
    for n in sizes:
        v, f = resize_mesh(v0, f0, n)
        heads[n] = (v, f)
        t_known, _ = timed(lambda: detect_landmarks(v, f, up=UP, forward=FWD))
        t_search, _ = timed(lambda: detect_landmarks(v, f), repeat=1)
        target = RayTarget(v, f)
        cam = frame_mesh(v, UP, FWD)
        t_render, _ = timed(lambda: render(None, None, cam, target=target), repeat=3)
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(f"{len(f):>9} {t_known:>8.2f} {t_search:>9.2f} {t_render:>9.3f} {peak:>9.0f}",
              flush=True)
        rows.append({"faces": len(f), "known_s": t_known, "search_s": t_search,
                     "render_s": t_render, "peak_mib": peak})

    v, f = heads[10_000]
    ref = detect_landmarks(v, f, up=UP, forward=FWD).points
    meds, p90s = [], []
    for rot in Rotation.create_group("O").as_matrix()[:args.rotations]:
        pts = detect_landmarks(v @ rot.T, f).points @ rot
        ok = np.isfinite(pts).all(1) & np.isfinite(ref).all(1)
        err = np.linalg.norm(pts[ok] - ref[ok], axis=1) * MM
        meds.append(np.median(err))
        p90s.append(np.percentile(err, 90))
    print(f"{len(meds)} axis-aligned rotations of the {len(f)}-face head: median landmark "
          f"disagreement {np.median(meds):.2f} mm (worst rotation {max(meds):.2f} mm, "
          f"worst p90 {max(p90s):.2f} mm)")
    if args.out:
        Path(args.out).write_text(json.dumps({
            "label": args.label, "sizes": rows,
            "rotations": {"count": len(meds), "faces": len(f),
                          "median_mm": float(np.median(meds)), "worst_median_mm": max(meds),
                          "worst_p90_mm": max(p90s)}}, indent=1) + "\n")


if __name__ == "__main__":
    main()
