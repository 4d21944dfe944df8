"""Per-case, per-region errors of refine variants on cached detections."""
import sys, os
sys.path.insert(0, "benchmarks")
import numpy as np
from detection_cases import CLASSES, CaseMaker, caricature_warp, sample_neutral
from detection_suite import MM
from toporig_cli.data.anchors import ict_landmark_anchors
from toporig_cli.data.ict import load_ict
import variants
from ab_regions import R
model = load_ict(None)
maker = CaseMaker(model, ict_landmark_anchors(model))
names = sys.argv[2].split(",")
n = int(sys.argv[3]) if len(sys.argv) > 3 else 12
verbose = os.environ.get("V")
for cls in sys.argv[1].split(","):
    det = np.load(f"scratch/car/det_{cls.replace(' ', '_')}.npz")
    acc = {m: {k: [] for k in R} for m in names}
    for k in range(n):
        ident = 1000 + k
        rng = np.random.default_rng([ident, k, CLASSES.index(cls)])
        effects = ""
        if "caricature" in cls:
            w = caricature_warp(model, sample_neutral(model, np.random.default_rng(ident)), np.random.default_rng([ident, k, CLASSES.index(cls)]))
            effects = "".join(sorted({("E" if o[1].get("radius") == 2.3 else "J" if o[0] == "widen_below" or o[1].get("radius") == 2.6 else "N") for o in w.ops}))
        case = maker.make(cls, ident, rng, k)
        pts = det[f"pts{k}"]
        t = case.to_ict(case.truth)
        line = f"{cls[:12]:12s} {k:2d} {effects:3s}"
        for m in names:
            p = getattr(variants, m)(case, pts)
            e = np.linalg.norm(case.to_ict(p) - t, axis=1) * MM
            for r, idx in R.items():
                v = e[idx]; acc[m][r].append(v[np.isfinite(v)])
            line += f" | {m} {np.nanmedian(e[:468]):.2f} br {np.nanmedian(e[R['brows']]):.2f} ey {np.nanmedian(e[R['eyes']]):.2f}"
        if verbose: print(line, flush=True)
    for m in acc:
        print(cls, m, " ".join(f"{r} {np.median(np.concatenate(acc[m][r])):.2f}" for r in R), flush=True)
#print([[(round(a,2), round(b,2)) for a,b in i] for i in variants.INFO])
