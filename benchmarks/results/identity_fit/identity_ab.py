import sys, numpy as np
from toporig_cli.data.dataset import DataDir
from toporig_cli.eval.protocol import split_records
from toporig_cli.eval.metrics import MASK_MM, pair_error
from toporig_cli.model.correction import corrected_deltas, load_correction
from toporig_cli.prior.expressions import PriorConfig, transfer_expressions
from toporig_cli.prior.refine import refine_points
from toporig_cli.controls import LEARNED
from toporig_cli.rig.slivers import sliver_groups, tie_slivers
data = DataDir(sys.argv[1]); split = sys.argv[2]; limit = None if sys.argv[3] == "all" else int(sys.argv[3])
V = {"id": PriorConfig(), "noid": PriorConfig(identity=None)}
corr = load_correction(); acc = {k: {} for k in V}
for rec in split_records(data, split, limit):
    s = data.load(rec); v = np.asarray(s.vertices, np.float64); f = np.asarray(s.faces, np.int64)
    groups = sliver_groups(v, f); line = []
    for key, cfg in V.items():
        lm = refine_points(v, f, s.landmarks, config=cfg)[0]
        pred = corrected_deltas(transfer_expressions(v, f, lm, LEARNED, config=cfg), corr); tie_slivers(pred, groups)
        es = []
        for k in np.flatnonzero(s.control_mask):
            e = pair_error(pred[k], s.deltas[k].astype(np.float64), s.mm_scale, MASK_MM)
            if e.count: es.append((e.mae, e.q95))
        acc[key].setdefault(s.stream, []).extend(es); line.append(f"{key} {np.mean([a for a, b in es]):.4f}/{np.mean([b for a, b in es]):.3f}")
    print(rec["identity"], rec["stream"], " ".join(line), flush=True)
for key, d in acc.items():
    print(f"{key:6s}", " ".join(f"{st} {np.mean([a for a, b in v]):.5f}/{np.mean([b for a, b in v]):.4f}" for st, v in sorted(d.items())), flush=True)
