"""A/B of prior corrections on a split: priors (refined landmarks) computed once per sample."""
import sys
from pathlib import Path
import numpy as np
from toporig_cli.data.dataset import DataDir
from toporig_cli.eval.protocol import split_records
from toporig_cli.eval.metrics import MASK_MM, pair_error
from toporig_cli.train.correction import _sample_prior
from toporig_cli.model.correction import load_correction
from toporig_cli.prior.template import bundled_template

data = DataDir(sys.argv[1]); split = sys.argv[2]; limit = int(sys.argv[3]) if sys.argv[3] != "all" else None
variants = {Path(p).parent.name: load_correction(Path(p)) for p in sys.argv[4:]}
tmpl = bundled_template()
acc = {k: {} for k in list(variants) + ["prior"]}
for rec in split_records(data, split, limit):
    s = data.load(rec); p = _sample_prior(s)
    for key, c in list(variants.items()) + [("prior", None)]:
        pred = p.deltas if c is None else p.deltas + c.term(p, tmpl.faces)
        for k in np.flatnonzero(s.control_mask):
            e = pair_error(pred[k], s.deltas[k].astype(np.float64), s.mm_scale, MASK_MM)
            if e.count:
                acc[key].setdefault(s.stream, []).append((e.mae, e.q95))
for key, d in acc.items():
    print(key, " ".join(f"{st} {np.mean([a for a, b in v]):.5f}/{np.mean([b for a, b in v]):.4f}" for st, v in sorted(d.items())), flush=True)
