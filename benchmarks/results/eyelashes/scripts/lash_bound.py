import sys, os; sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import numpy as np
from lash_ids import ict_ids
from toporig_cli.data.ict import load_ict
from toporig_cli.data.dataset import DataDir
from toporig_cli.eval.protocol import split_records
from toporig_cli.eval.metrics import MASK_MM, pair_error
from toporig_cli.model.correction import corrected_deltas, load_correction
from toporig_cli.prior.expressions import transfer_expressions
from toporig_cli.prior.refine import refine_points
from toporig_cli.controls import LEARNED
from toporig_cli.rig.slivers import sliver_groups, tie_slivers
m = load_ict(None); corr = load_correction(None)
data = DataDir("data_cache/build1")
split = sys.argv[1] if len(sys.argv) > 1 else "test"
tot = {"asis": [], "fixed": []}
for rec in split_records(data, split, None):
    if rec["stream"] != "ict": continue
    ids, spec = ict_ids(m, rec["identity"])
    lash = m.part_mask("eyelashes")[ids]
    s = data.load(rec); v = np.asarray(s.vertices, float); f = np.asarray(s.faces, np.int64)
    if lash.any():
        lm = refine_points(v, f, s.landmarks)[0]
        pred = corrected_deltas(transfer_expressions(v, f, lm, LEARNED), corr); tie_slivers(pred, sliver_groups(v, f))
        fixed = pred.copy(); fixed[:, lash] = s.deltas[:, lash]
        for name, p in (("asis", pred), ("fixed", fixed)):
            es = [pair_error(p[k], s.deltas[k].astype(float), s.mm_scale, MASK_MM) for k in np.flatnonzero(s.control_mask)]
            es = [(e.mae, e.q95) for e in es if e.count]
            tot[name].append(np.mean(es, 0))
        print(rec["identity"], "lash", int(lash.sum()), "asis", tot["asis"][-1].round(4), "fixed", tot["fixed"][-1].round(4), flush=True)
    else:
        print(rec["identity"], "no lashes", flush=True)
