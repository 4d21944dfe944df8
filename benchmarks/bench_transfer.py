"""Benchmark the classical fit-and-transfer pipeline on remeshed ICT identities.

Each case: neutral + random identity (N(0,1) over the 100 modes), face+head region plus
eyeballs, pymeshlab isotropic remesh, random similarity (scale 0.005-30, any rotation).
The known answer is ICT's deltas at the remeshed vertices by closest-point barycentric
interpolation on the identity's triangles of the same part (a remeshed eyeball component reads
ICT's eyeball, not the eyelid touching it); ``plain_ref_*`` use the closest point over all
triangles. Errors are in mm at 240 mm head height (extent of
the remeshed neutral along its up axis), per control on vertices whose reference displacement
exceeds 0.01 mm, then averaged over the 45 learned controls; the zero-displacement baseline is
scored on the same mask.

    python benchmarks/bench_transfer.py --identities 3 [--landmarks detect|exact68] [--out r.json]
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from fitting_cases import (part_ids, random_similarity, reference_deltas,  # noqa: E402
                           region_mesh, remesh, score)

from toporig_cli import controls  # noqa: E402
from toporig_cli.data.anchors import ict_landmark_anchors  # noqa: E402
from toporig_cli.prior.fit import TemplateAnchors  # noqa: E402
from toporig_cli.prior.transfer import fit_and_transfer  # noqa: E402
from toporig_cli.data.ict import load_ict  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ict", default=None)
    ap.add_argument("--identities", type=int, default=3)
    ap.add_argument("--seed", type=int, default=100)
    ap.add_argument("--edges", default="0.4,0.6,0.8", help="remesh edge lengths (cm), cycled")
    ap.add_argument("--landmarks", choices=("detect", "exact68"), default="detect")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    ict = load_ict(args.ict)
    edges = [float(e) for e in args.edges.split(",")]
    names = controls.LEARNED
    kidx = [controls.ICT_NAMES.index(n) for n in names]
    anchors = (TemplateAnchors.from_vertices(ict.landmarks68)
               if args.landmarks == "exact68" else ict_landmark_anchors(ict))
    rows, per_control, per_control_zero = [], [], []
    for i in range(args.identities):
        rng = np.random.default_rng(args.seed + i)
        v, f, ids = region_mesh(ict, rng.normal(size=100))
        rv, rf = remesh(v, f, edges[i % len(edges)], iterations=4)
        d_ict = ict.expressions[kidx][:, ids].astype(np.float64)
        ref = reference_deltas(v, f, d_ict, rv, rf, part_ids(ids))
        sim = random_similarity(rng)
        tv = sim.apply(rv)
        t0 = time.perf_counter()
        if args.landmarks == "detect":
            from toporig_cli.landmarks import detect_landmarks

            lm = detect_landmarks(tv, rf)
        else:
            lm = sim.apply(v[ict.landmarks68])
        t_det = time.perf_counter() - t0
        res = fit_and_transfer(tv, rf, lm, ict, names, template_anchors=anchors)
        t_all = time.perf_counter() - t0
        pred = sim.inverse().apply_vectors(res.deltas)
        s = score(pred, ref, 240.0 / np.ptp(rv[:, 1]))
        sn = score(pred, reference_deltas(v, f, d_ict, rv), 240.0 / np.ptp(rv[:, 1]))
        row = {"identity": i, "vertices": len(rv), "edge_cm": edges[i % len(edges)],
               "mae_mm": float(np.nanmean(s["mae"])), "q95_mm": float(np.nanmean(s["q95"])),
               "zero_mae_mm": float(np.nanmean(s["zero_mae"])),
               "zero_q95_mm": float(np.nanmean(s["zero_q95"])),
               "plain_ref_mae_mm": float(np.nanmean(sn["mae"])),
               "plain_ref_q95_mm": float(np.nanmean(sn["q95"])),
               "plain_ref_zero_mae_mm": float(np.nanmean(sn["zero_mae"])),
               "detect_s": t_det, "fit_transfer_s": res.timings["total"], "total_s": t_all}
        rows.append(row)
        per_control.append(s["mae"])
        per_control_zero.append(s["zero_mae"])
        print(json.dumps({k: round(x, 4) if isinstance(x, float) else x
                          for k, x in row.items()}), flush=True)
    pc = np.nanmean(np.stack(per_control), axis=0)
    pz = np.nanmean(np.stack(per_control_zero), axis=0)
    summary = {k: float(np.mean([r[k] for r in rows])) for k in rows[0] if k.endswith(("_mm",
                                                                                       "_s"))}
    summary["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    summary["landmarks"] = args.landmarks
    print("summary", json.dumps({k: round(x, 4) if isinstance(x, float) else x
                                 for k, x in summary.items()}))
    print("worst controls (MAE mm):", ", ".join(f"{names[k]} {pc[k]:.3f}"
                                                for k in np.argsort(-pc)[:8]))
    rel = pc / pz
    print("worst controls (MAE / zero MAE):", ", ".join(f"{names[k]} {rel[k]:.2f}"
                                                      for k in np.argsort(-rel)[:8]))
    if args.out:
        args.out.write_text(json.dumps({"summary": summary, "cases": rows, "per_control_mae_mm":
                                        dict(zip(names, map(float, pc))),
                                        "per_control_zero_mae_mm":
                                        dict(zip(names, map(float, pz)))}, indent=1))


if __name__ == "__main__":
    main()
