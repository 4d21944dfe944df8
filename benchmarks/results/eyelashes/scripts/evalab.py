"""toporig per sample on a split: python evalab.py SPLIT LIMIT OUT.txt"""
import sys, numpy as np
from toporig_cli.data.dataset import DataDir
from toporig_cli.eval.protocol import split_records
from toporig_cli.eval.metrics import MASK_MM, pair_error
from toporig_cli.model.correction import corrected_deltas, load_correction
from toporig_cli.prior.expressions import transfer_expressions
from toporig_cli.prior.refine import refine_points
from toporig_cli.controls import LEARNED
from toporig_cli.rig.slivers import sliver_groups, tie_slivers
data = DataDir("data_cache/build1"); split = sys.argv[1]; limit = None if sys.argv[2] == "all" else int(sys.argv[2])
corr = load_correction(None); acc = {}
out = open(sys.argv[3], "w")
for rec in split_records(data, split, limit):
    s = data.load(rec); v = np.asarray(s.vertices, np.float64); f = np.asarray(s.faces, np.int64)
    lm = refine_points(v, f, s.landmarks)[0]
    pred = corrected_deltas(transfer_expressions(v, f, lm, LEARNED), corr); tie_slivers(pred, sliver_groups(v, f))
    es = []
    for k in np.flatnonzero(s.control_mask):
        e = pair_error(pred[k], s.deltas[k].astype(np.float64), s.mm_scale, MASK_MM)
        if e.count: es.append((e.mae, e.q95))
    acc.setdefault(s.stream, []).extend(es)
    line = f"{rec['identity']} {s.stream} {np.mean([a for a, b in es]):.4f}/{np.mean([b for a, b in es]):.3f}"
    print(line, flush=True); out.write(line + "\n"); out.flush()
for st, v in sorted(acc.items()):
    line = f"{st} {np.mean([a for a, b in v]):.5f}/{np.mean([b for a, b in v]):.4f}"
    print(line); out.write(line + "\n")
