import sys, numpy as np
from dataclasses import replace
from pathlib import Path
from toporig_cli.data.dataset import DataDir
from toporig_cli.eval.protocol import split_records
from toporig_cli.eval.metrics import MASK_MM, pair_error
from toporig_cli.model.correction import corrected_deltas, load_correction
from toporig_cli.prior.expressions import PriorConfig, CLASSICAL, transfer_expressions
from toporig_cli.prior.refine import refine_points
from toporig_cli.rig.slivers import sliver_groups, tie_slivers
data = DataDir("data_cache/build1"); split = sys.argv[1]; limit = int(sys.argv[2])
corr = load_correction(Path(sys.argv[3]))
C = ("eyeBlink_L", "eyeBlink_R")
D = PriorConfig()
V = {"top": D, "smooth2": replace(D, smooth=2), "noreg": replace(D, register=None), "noid": replace(D, identity=None),
     "tps1": replace(D, smoothing=1.0), "smlids": replace(D, smooth_lids=True), "noclose": replace(D, close_lids=False),
     "classical": CLASSICAL}
acc = {}
for rec in split_records(data, split, limit):
    s = data.load(rec); v = np.asarray(s.vertices, np.float64); f = np.asarray(s.faces, np.int64)
    groups = sliver_groups(v, f)
    lm = refine_points(v, f, s.landmarks)[0]
    from toporig_cli.controls import LEARNED
    ks = [LEARNED.index(c) for c in C]
    line = []
    for name, cfg in V.items():
        for lmname, L in (("ref", lm), ("det", s.landmarks)):
            if name != "classical" and lmname == "det": continue
            pr = transfer_expressions(v, f, L, C, config=cfg)
            for cn, cc in (("raw", None), ("corr", corr)):
                p = pr.deltas.copy() if cc is None else corrected_deltas(pr, cc)
                tie_slivers(p, groups)
                for j, k in enumerate(ks):
                    if not s.control_mask[k]: continue
                    e = pair_error(p[j], s.deltas[k].astype(np.float64), s.mm_scale, MASK_MM)
                    if e.count: acc.setdefault((s.stream, name, lmname, cn), []).append((e.mae, e.q95))
    print(rec["identity"], rec["stream"], flush=True)
for key in sorted(acc):
    m = np.mean(acc[key], 0); print(key, f"{m[0]:.4f}/{m[1]:.3f}", len(acc[key]))
