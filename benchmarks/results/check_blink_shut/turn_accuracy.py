"""Is a turned blink (rig.lid_shut forced on every eye) about as accurate as the learned one on
val heads whose learned blink shuts? Error vs ICT's own blink on skin vertices."""
import sys, numpy as np, trimesh
from pathlib import Path
import toporig_cli.rig.lid_shut as ls
from toporig_cli.eval.heads import load_head
from toporig_cli.eval.baselines import make_methods
from toporig_cli.eval.metrics import mm_scale
from toporig_cli.controls import LEARNED
(m,) = make_methods(("toporig",))
ctl = ("eyeBlink_L", "eyeBlink_R")
rows = []
for s in sys.argv[1:]:
    z = np.load(f"data_cache/build1/samples/{s}.npz")
    if z["eye_mask"].sum() == 0: continue
    path = Path(f"/tmp/valheads/{s}.obj"); path.parent.mkdir(exist_ok=True)
    trimesh.Trimesh(z["vertices"], z["faces"], process=False).export(path)
    head, neutral = load_head(path)
    sc = mm_scale(neutral.landmarks.head_height)
    truth = z["deltas"][[LEARNED.index(c) for c in ctl]]
    skin = ~z["eye_mask"].astype(bool)
    out = {}
    for lim in (ls.OPEN_LIMIT, -1.0):
        saved = ls.OPEN_LIMIT; ls.OPEN_LIMIT = lim
        d = m.predict(head, ctl); ls.OPEN_LIMIT = saved
        for i, c in enumerate(ctl):
            mv = skin & (np.linalg.norm(truth[i], axis=1) * sc > 0.01)
            err = np.abs(d[i][mv] - truth[i][mv]).mean() * sc
            q95 = np.quantile(np.linalg.norm(d[i][mv] - truth[i][mv], axis=1) * sc, 0.95)
            out[(lim, c)] = (err, q95)
    print(s, {f"{'turned' if k[0] < 0 else 'shipped'} {k[1]}": tuple(round(float(x), 3) for x in v) for k, v in out.items()}, flush=True)
    rows.append(out)
for lim, name in ((0.03, "shipped"), (-1.0, "turned")):
    e = [r[(lim if lim > 0 else -1.0, c)] for r in rows for c in ctl]
    print(name, "mean MAE %.3f  mean Q95 %.3f" % (np.mean([x[0] for x in e]), np.mean([x[1] for x in e])))
