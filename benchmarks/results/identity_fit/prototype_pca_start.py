"""PCA identity start on the bundled template (ICT modes carried by closest point onto the reshaped ICT neutral)."""
import sys, numpy as np
from dataclasses import replace
from toporig_cli.data.dataset import DataDir
from toporig_cli.data.ict import load_ict
from toporig_cli.data.anchors import ict_landmark_anchors
from toporig_cli.eval.protocol import split_records
from toporig_cli.eval.metrics import MASK_MM, pair_error
from toporig_cli.prior.expressions import transfer_expressions
from toporig_cli.prior.template import Template, ict_region, bundled_template
from toporig_cli.prior.refine import refine_points
from toporig_cli.prior.align import align_landmarks
from toporig_cli.prior.surface import closest_on_surface
from toporig_cli.model.correction import corrected_deltas, load_correction
from toporig_cli.controls import LEARNED
from toporig_cli.rig.slivers import sliver_groups, tie_slivers
NM = int(sys.argv[4]); LAM = float(sys.argv[5]); WS = float(sys.argv[6]) if len(sys.argv) > 6 else 0.3
ict = load_ict('/work/shared/ict-facekit'); base = Template.from_ict(ict, ict_landmark_anchors(ict))
region, _ = ict_region(ict)
coeffs = np.random.default_rng(0).normal(0.0, 1.0, len(ict.identity_modes)) * 0.3
neutral = base.vertices + np.tensordot(coeffs, ict.identity_modes[:, region], axes=1)
T = bundled_template()
modes = np.asarray(ict.identity_modes[:NM][:, region], np.float64)
Bm = np.zeros((NM, len(T.vertices), 3)); maxd = 0
for g in np.unique(T.group):
    sel = np.flatnonzero(T.group == g); allowed = base.group[base.faces[:, 0]] == g
    fi, b, d, _ = closest_on_surface(neutral, base.faces, T.vertices[sel], allowed=allowed)
    Bm[:, sel] = np.einsum("mj,imjc->imc", b, modes[:, base.faces[fi]]); print("group", g, "carry dist max", d.max(), "median", np.median(d), file=sys.stderr)
B = Bm
A = T.anchors
L0 = A.evaluate(T.vertices)
LB = np.einsum("lj,iljc->ilc", np.nan_to_num(A.weights), B[:, A.ids])
skin = np.flatnonzero(T.group == 0)[::4]
def pca_fit(v, f, lm, rounds=3):
    to_t, _ = align_landmarks(lm, L0); tlm = to_t.apply(lm); tv = to_t.apply(v)
    ok = np.isfinite(tlm).all(1) & np.isfinite(L0).all(1); ok[468:] = False
    M = LB[:, ok].reshape(NM, -1).T; r = (tlm[ok] - L0[ok]).ravel()
    reg = LAM * len(r) / 1000 * np.eye(NM)
    c = np.linalg.solve(M.T @ M + reg, M.T @ r)
    for _ in range(rounds):
        X = T.vertices + np.einsum("i,inc->nc", c, B)
        fi, b, d, _ = closest_on_surface(tv, f, X[skin])
        tgt = np.einsum("mj,mjc->mc", b, tv[f[fi]]); good = d < 3 * np.median(d)
        Ms = B[:, skin[good]].reshape(NM, -1).T; rs = (tgt[good] - T.vertices[skin[good]]).ravel()
        w = np.sqrt(WS * len(r) / len(rs))
        Mt = np.r_[M, w * Ms]; rt = np.r_[r, w * rs]
        c = np.linalg.solve(Mt.T @ Mt + reg, Mt.T @ rt)
    return replace(T, vertices=T.vertices + np.einsum("i,inc->nc", c, B))
data = DataDir(sys.argv[1]); acc = {}; corr = load_correction()
for rec in split_records(data, sys.argv[2], int(sys.argv[3])):
    s = data.load(rec); v = np.asarray(s.vertices, np.float64); f = np.asarray(s.faces, np.int64)
    lm = refine_points(v, f, s.landmarks)[0]; groups = sliver_groups(v, f)
    for key, tm in (("bundled", T), ("pca", pca_fit(v, f, lm))):
        p = transfer_expressions(v, f, lm, LEARNED, template=tm)
        for ck, c in (("corr", corr), ("nocorr", None)):
            pred = corrected_deltas(p, c) if c else np.array(p.deltas); tie_slivers(pred, groups)
            for k in np.flatnonzero(s.control_mask):
                e = pair_error(pred[k], s.deltas[k].astype(np.float64), s.mm_scale, MASK_MM)
                if e.count: acc.setdefault((key, ck), {}).setdefault(s.stream, []).append((e.mae, e.q95))
    print(rec["identity"], rec["stream"], file=sys.stderr, flush=True)
for key, d in acc.items():
    print(f"{str(key):22s}", " ".join(f"{st} {np.mean([a for a, b in v]):.5f}/{np.mean([b for a, b in v]):.4f}" for st, v in sorted(d.items())), flush=True)
