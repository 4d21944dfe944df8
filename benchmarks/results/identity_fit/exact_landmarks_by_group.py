import sys, json, numpy as np
sys.path.insert(0, "benchmarks")
from toporig_cli.data.dataset import DataDir
from toporig_cli.eval.metrics import MASK_MM, pair_error
from toporig_cli.model.correction import corrected_deltas, load_correction
from toporig_cli.prior.expressions import transfer_expressions
from toporig_cli.prior.refine import refine_points
from toporig_cli.controls import LEARNED
from toporig_cli.rig.slivers import sliver_groups, tie_slivers
from toporig_cli.landmarks.detect import RIGHT_EYE_RING, LEFT_EYE_RING
R = {"lips": [61,146,91,181,84,17,314,405,321,375,291,185,40,39,37,0,267,269,270,409,78,95,88,178,87,14,317,402,318,324,308,191,80,81,82,13,312,311,310,415],
 "brows": [276,283,282,295,285,300,293,334,296,336,46,53,52,65,55,70,63,105,66,107],
 "oval": [10,338,297,332,284,251,389,356,454,323,361,288,397,365,379,378,400,377,152,148,176,149,150,136,172,58,132,93,234,127,162,21,54,103,67,109],
 "eyes": list(RIGHT_EYE_RING) + list(LEFT_EYE_RING) + list(range(468, 478))}
R["rest"] = sorted(set(range(468)) - set(sum(R.values(), [])))
R["none"] = []
R["all"] = list(range(478))
root = sys.argv[1]; data = DataDir(root); g = np.load(f"{root}/ict_template_landmarks.npz")
corr = load_correction(); acc = {}
for rec in [r for r in json.load(open(f"{root}/manifest.json"))["samples"] if r["stream"]=="ict" and r["num_faces"]==48836]:
    s = data.load(rec); v = np.asarray(s.vertices, np.float64); f = np.asarray(s.faces, np.int64)
    gt = np.einsum("lj,ljc->lc", g["bary"], v[f[g["face"]]])
    ref = refine_points(v, f, s.landmarks)[0]; groups = sliver_groups(v, f)
    for key, idx in R.items():
        lm = ref.copy(); lm[idx] = gt[idx]
        pred = corrected_deltas(transfer_expressions(v, f, lm, LEARNED), corr); tie_slivers(pred, groups)
        for k in np.flatnonzero(s.control_mask):
            e = pair_error(pred[k], s.deltas[k].astype(np.float64), s.mm_scale, MASK_MM)
            if e.count: acc.setdefault(key, []).append((e.mae, e.q95))
    print(rec["identity"], file=sys.stderr, flush=True)
for k, v in acc.items(): print(f"{k:6s} {np.mean([a for a,b in v]):.5f}/{np.mean([b for a,b in v]):.4f}")
