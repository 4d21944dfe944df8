"""val/test A/B of prior identity settings x corrections. usage: valab.py SPLIT LIMIT corr1,corr2 ridge1,ridge2"""
import sys, numpy as np
from dataclasses import replace
from toporig_cli.data.dataset import DataDir
from toporig_cli.eval.protocol import split_records
from toporig_cli.eval.metrics import MASK_MM, pair_error
from toporig_cli.model.correction import corrected_deltas, load_correction
from toporig_cli.prior.expressions import PriorConfig, transfer_expressions
from toporig_cli.prior.identity import IdentityConfig
from toporig_cli.prior.refine import refine_points
from toporig_cli.controls import LEARNED
from toporig_cli.rig.slivers import sliver_groups, tie_slivers
from pathlib import Path
data = DataDir("data_cache/build1"); split = sys.argv[1]; limit = None if sys.argv[2] == "all" else int(sys.argv[2])
corrs = {c: (None if c == "none" else load_correction(None if c == "bundled" else Path(c))) for c in sys.argv[3].split(",")}
ridges = [float(r) for r in sys.argv[4].split(",")]
acc = {}
for rec in split_records(data, split, limit):
    s = data.load(rec); v = np.asarray(s.vertices, np.float64); f = np.asarray(s.faces, np.int64)
    groups = sliver_groups(v, f); line = []
    for r in ridges:
        cfg = PriorConfig(identity=None) if r < 0 else PriorConfig(identity=replace(IdentityConfig(), ridge=r))
        lm = refine_points(v, f, s.landmarks, config=cfg)[0]
        prior = transfer_expressions(v, f, lm, LEARNED, config=cfg)
        for cn, corr in corrs.items():
            pred = prior.deltas.copy() if corr is None else corrected_deltas(prior, corr)
            tie_slivers(pred, groups)
            es = []
            for k in np.flatnonzero(s.control_mask):
                e = pair_error(pred[k], s.deltas[k].astype(np.float64), s.mm_scale, MASK_MM)
                if e.count: es.append((e.mae, e.q95))
            key = (r, cn); acc.setdefault(key, {}).setdefault(s.stream, []).extend(es)
            line.append(f"r{r}/{Path(cn).parent.name or cn} {np.mean([a for a, b in es]):.4f}/{np.mean([b for a, b in es]):.3f}")
    print(rec["identity"], rec["stream"], " ".join(line), flush=True)
for key, d in acc.items():
    print(f"{key}", " ".join(f"{st} {np.mean([a for a, b in v]):.5f}/{np.mean([b for a, b in v]):.4f}" for st, v in sorted(d.items())), flush=True)
