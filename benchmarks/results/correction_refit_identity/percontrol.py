import sys, numpy as np
from pathlib import Path
from toporig_cli.data.dataset import DataDir
from toporig_cli.eval.protocol import split_records
from toporig_cli.eval.metrics import MASK_MM, pair_error
from toporig_cli.model.correction import corrected_deltas, load_correction
from toporig_cli.prior.expressions import CLASSICAL, transfer_expressions
from toporig_cli.prior.refine import refine_points
from toporig_cli.controls import LEARNED
from toporig_cli.rig.slivers import sliver_groups, tie_slivers
data = DataDir("data_cache/build1"); split = sys.argv[1]; limit = int(sys.argv[2]); stream = sys.argv[3]
corr = load_correction(Path(sys.argv[4]))
acc = {}
for rec in split_records(data, split, limit):
    if rec["stream"] != stream: continue
    s = data.load(rec); v = np.asarray(s.vertices, np.float64); f = np.asarray(s.faces, np.int64)
    groups = sliver_groups(v, f)
    lm = refine_points(v, f, s.landmarks)[0]
    preds = {"toporig": corrected_deltas(transfer_expressions(v, f, lm, LEARNED), corr),
             "rbf": transfer_expressions(v, f, s.landmarks, LEARNED, config=CLASSICAL).deltas.copy()}
    for name, p in preds.items():
        tie_slivers(p, groups)
        for k in np.flatnonzero(s.control_mask):
            e = pair_error(p[k], s.deltas[k].astype(np.float64), s.mm_scale, MASK_MM)
            if e.count: acc.setdefault((name, LEARNED[k]), []).append((e.mae, e.q95))
    print(rec["identity"], flush=True)
tot = {n: np.mean([x for (m, c), l in acc.items() if m == n for x in l], 0) for n in ("toporig", "rbf")}
n = sum(len(l) for (m, c), l in acc.items() if m == "rbf")
print("total", tot)
rows = []
for c in LEARNED:
    if ("rbf", c) not in acc: continue
    t = np.mean(acc[("toporig", c)], 0); r = np.mean(acc[("rbf", c)], 0); w = len(acc[("rbf", c)]) / n
    rows.append((w * (t[1] - 0.85 * r[1]), c, t, r))
for d, c, t, r in sorted(rows, reverse=True):
    print(f"{c:18s} top {t[0]:.4f}/{t[1]:.3f} rbf {r[0]:.4f}/{r[1]:.3f} ratio {t[0]/r[0]:.3f}/{t[1]/r[1]:.3f} excessQ95 {d:+.4f}")
