"""val: identity fit with its displacement faded out around the eyes (the lids keep the template's shape)."""
import sys, numpy as np
import toporig_cli.prior.expressions as ex
from toporig_cli.prior.identity import fit_identity as _fit
from toporig_cli.landmarks.detect import LEFT_EYE_RING, RIGHT_EYE_RING
from toporig_cli.prior.refine import refine_points
from toporig_cli.data.dataset import DataDir
from toporig_cli.eval.protocol import split_records
from toporig_cli.eval.metrics import MASK_MM, pair_error
from toporig_cli.model.correction import corrected_deltas, load_correction
from toporig_cli.prior.expressions import transfer_expressions
from toporig_cli.controls import LEARNED
from toporig_cli.rig.slivers import sliver_groups, tie_slivers
RING = np.r_[LEFT_EYE_RING, RIGHT_EYE_RING]
cur = {"fade": None}
def fit(template_v, modes, skin, template_lm, mode_lm, head_v, head_f, head_lm, config):
    out = _fit(template_v, modes, skin, template_lm, mode_lm, head_v, head_f, head_lm, config)
    if cur["fade"] is None: return out
    r0, r1 = cur["fade"]
    width = np.linalg.norm(template_lm[33] - template_lm[133])
    from scipy.spatial import cKDTree
    d = cKDTree(template_lm[RING]).query(template_v)[0] / width
    keep = np.clip((d - r0) / (r1 - r0), 0.0, 1.0)[:, None]
    return template_v + (out - template_v) * keep
ex.fit_identity = fit
MODES = {"id": None, "fade0.3-0.8": (0.3, 0.8), "fade0.6-1.2": (0.6, 1.2)}
data = DataDir("data_cache/build1"); stream = sys.argv[1]
corr = load_correction()
acc = {}
for rec in split_records(data, "val", 10):
    if rec["stream"] != stream: continue
    s = data.load(rec); v = np.asarray(s.vertices, np.float64); f = np.asarray(s.faces, np.int64)
    groups = sliver_groups(v, f); line = []
    for name, fade in MODES.items():
        cur["fade"] = fade
        lm = refine_points(v, f, s.landmarks)[0]
        pr = transfer_expressions(v, f, lm, LEARNED)
        for cn, cc in (("raw", None), ("corr", corr)):
            p = pr.deltas.copy() if cc is None else corrected_deltas(pr, cc)
            tie_slivers(p, groups)
            for k in np.flatnonzero(s.control_mask):
                e = pair_error(p[k], s.deltas[k].astype(np.float64), s.mm_scale, MASK_MM)
                if e.count: acc.setdefault((name, cn, LEARNED[k].startswith("eyeBlink")), []).append((e.mae, e.q95))
    print(rec["identity"], flush=True)
for name in MODES:
    for cn in ("raw", "corr"):
        a = acc[(name, cn, False)] + acc[(name, cn, True)]; b = acc[(name, cn, True)]
        print(stream, name, cn, "all %.5f/%.4f" % tuple(np.mean(a, 0)), "blinks %.4f/%.3f" % tuple(np.mean(b, 0)), flush=True)
