"""Per-control A/B of corrections on a split (eye rows)."""
import sys
from pathlib import Path
import numpy as np
from toporig_cli.data.dataset import DataDir
from toporig_cli.eval.protocol import split_records
from toporig_cli.eval.metrics import MASK_MM, pair_error
from toporig_cli.train.correction import _sample_prior
from toporig_cli.model.correction import load_correction
from toporig_cli.prior.template import bundled_template
from toporig_cli.controls import LEARNED
data = DataDir(sys.argv[1]); split = sys.argv[2]; limit = int(sys.argv[3])
names = sys.argv[4].split(",")
variants = {Path(p).parent.name: load_correction(Path(p)) for p in sys.argv[5:]}
tmpl = bundled_template()
acc = {}
for rec in split_records(data, split, limit):
    s = data.load(rec); p = _sample_prior(s)
    for key, c in [("prior", None)] + list(variants.items()):
        pred = p.deltas if c is None else p.deltas + c.term(p, tmpl.faces)
        for n in names:
            k = LEARNED.index(n)
            if not s.control_mask[k]:
                continue
            e = pair_error(pred[k], s.deltas[k].astype(np.float64), s.mm_scale, MASK_MM)
            if e.count:
                acc.setdefault((n, s.stream, key), []).append((e.mae, e.q95))
for n in names:
    for st in ("ict", "transfer"):
        print(n.ljust(12), st[:3], " ".join(f"{key} {np.mean([a for a, b in acc[(n, st, key)]]):.4f}/{np.mean([b for a, b in acc[(n, st, key)]]):.3f}" for key in ["prior"] + list(variants) if (n, st, key) in acc))
