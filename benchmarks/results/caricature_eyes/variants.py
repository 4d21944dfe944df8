import numpy as np
from toporig_cli.prior.refine import refine_points
def mp(case, pts): return pts
def ref1(case, pts): return refine_points(case.vertices, case.faces, pts)[0]
def ref2(case, pts): return ref1(case, ref1(case, pts))

from toporig_cli.prior.expressions import fit_to_head
from toporig_cli.prior.template import bundled_template, GROUPS
from toporig_cli.prior.surface import closest_on_surface
from toporig_cli.landmarks.detect import RIGHT_EYE_RING, LEFT_EYE_RING
import os
TM = bundled_template()
EG = GROUPS.index("eyeballs")
SIG = float(os.environ.get("SIG", "2.0"))
def sphere(p):
    a = np.c_[2 * p, np.ones(len(p))]; b = (p * p).sum(1)
    x = np.linalg.lstsq(a, b, rcond=None)[0]; c = x[:3]
    return c, np.sqrt(x[3] + c @ c)
T_EYES = []
for side in (1, -1):
    sel = (TM.group == EG) & (np.sign(TM.vertices[:, 0]) == side)
    T_EYES.append(sphere(TM.vertices[sel]))
def _ring_dist(lm, ring, c):
    return np.nanmedian(np.linalg.norm(lm[ring] - c, axis=1))
INFO = []
def eyescale_pts(case, pts):
    fit = fit_to_head(case.vertices, case.faces, pts, TM)
    tlm = fit.landmarks.copy()
    info = []
    for side, (tc, tr) in zip((1, -1), T_EYES):
        sel = (fit.head_group == EG) & (np.sign(fit.head[:, 0]) == side)
        if sel.sum() < 10: continue
        c, r = sphere(fit.head[sel])
        ring = min((RIGHT_EYE_RING, LEFT_EYE_RING), key=lambda g: np.linalg.norm(np.nanmean(tlm[g], 0) - c))
        d_t = _ring_dist(TM.landmarks, ring, tc) / tr
        d_h = _ring_dist(tlm, ring, c) / r
        s = d_t / d_h
        info.append((r / tr, s))
        if abs(s - 1) < 0.1: continue
        d = tlm - c
        dist = np.linalg.norm(d, axis=1)
        sig = SIG * tr
        g = np.exp(-dist**2 / (2 * sig**2))
        a = (s - 1) / np.exp(-(d_h * r)**2 / (2 * sig**2))
        tlm = c + d * (1 + a * g)[:, None]
    INFO.append(info)
    if np.allclose(tlm, fit.landmarks, equal_nan=True): return pts
    world = fit.to_template.inverse().apply(tlm)
    skin = fit.head_group[case.faces[:, 0]] == 0
    ok = np.isfinite(world).all(1)
    f, b, _, _ = closest_on_surface(case.vertices, case.faces, world[ok], allowed=skin)
    out = pts.copy()
    out[ok] = np.einsum("mj,mjc->mc", b, case.vertices[case.faces[f]])
    return out
def eyes1(case, pts): return eyescale_pts(case, pts)
def eyesref(case, pts): return ref1(case, eyescale_pts(case, pts))
from ab_regions import R as _R
from toporig_cli.prior.refine import DETECTED
def _read_anchors(case, pts, fit):
    """pts with the non-contour landmarks read off the fitted template (as prior.refine)."""
    fitted = fit.to_template.inverse().apply(TM.anchors.evaluate(fit.template))
    move = np.isfinite(fitted).all(1) & np.isfinite(pts).all(1)
    move[DETECTED[DETECTED < len(move)]] = False
    out = pts.copy()
    f, b, _, _ = closest_on_surface(case.vertices, case.faces, fitted[move])
    out[move] = np.einsum("mj,mjc->mc", b, case.vertices[case.faces[f]])
    return out
def _refine_drop(case, pts, drop):
    q = pts.copy(); q[drop] = np.nan
    return _read_anchors(case, pts, fit_to_head(case.vertices, case.faces, q, TM))
def nobrow(case, pts): return _refine_drop(case, pts, _R["brows"])
def nobrow2(case, pts): return _refine_drop(case, nobrow(case, pts), _R["brows"])
from dataclasses import replace as _replace
from toporig_cli.prior.fit import TemplateAnchors
NP = int(os.environ.get("NP", "16"))
DROPB = os.environ.get("DROPB", "1") == "1"
def _eye_pseudo(fit):
    ids, world_t = [], []
    for side, (tc, tr) in zip((1, -1), T_EYES):
        sel = (fit.head_group == EG) & (np.sign(fit.head[:, 0]) == side)
        if sel.sum() < 10: return None
        c, r = sphere(fit.head[sel])
        tsel = np.flatnonzero((TM.group == EG) & (np.sign(TM.vertices[:, 0]) == side))
        pick = tsel[np.linspace(0, len(tsel) - 1, NP).astype(int)]
        ids.append(pick)
        world_t.append(c + (TM.vertices[pick] - tc) * (r / tr))
        ratio = r / tr
    return np.concatenate(ids), np.concatenate(world_t), ratio
def eyeball(case, pts):
    fit0 = fit_to_head(case.vertices, case.faces, pts, TM)
    ps = _eye_pseudo(fit0)
    if ps is None or abs(ps[2] - 1) < 0.15: return ref1(case, pts)

    ids, tpts, _ = ps
    a = TM.anchors
    k = a.ids.shape[1]
    new_ids = np.r_[a.ids, np.c_[ids, np.repeat(ids[:, None], k - 1, 1)]]
    new_w = np.r_[a.weights, np.c_[np.ones(len(ids)), np.zeros((len(ids), k - 1))]]
    tm2 = _replace(TM, anchors=TemplateAnchors(new_ids, new_w))
    q = pts.copy()
    if DROPB: q[_R["brows"]] = np.nan
    q = np.r_[q, fit0.to_template.inverse().apply(tpts)]
    return _read_anchors(case, pts, fit_to_head(case.vertices, case.faces, q, tm2))
from toporig_cli.prior.expressions import PriorConfig as _PC
from toporig_cli.prior.register import RegisterConfig as _RC
def _cfg(**kw):
    reg = kw.pop("reg", None)
    c = _replace(_PC(), **kw)
    if reg is not None: c = _replace(c, register=_replace(_RC(), **reg))
    return c
def _ref_cfg(case, pts, cfg, drop=None):
    q = pts.copy()
    if drop is not None: q[drop] = np.nan
    return _read_anchors(case, pts, fit_to_head(case.vertices, case.faces, q, TM, cfg))
def tps3(case, pts): return _ref_cfg(case, pts, _cfg(smoothing=3.0))
def tps1(case, pts): return _ref_cfg(case, pts, _cfg(smoothing=1.0))
def tps03(case, pts): return _ref_cfg(case, pts, _cfg(smoothing=0.3))
def nb_tps1(case, pts): return _ref_cfg(case, pts, _cfg(smoothing=1.0), _R["brows"])
def nb_tps03(case, pts): return _ref_cfg(case, pts, _cfg(smoothing=0.3), _R["brows"])
def regloose(case, pts): return _ref_cfg(case, pts, _cfg(reg=dict(stiffness=(20.0, 5.0, 2.0, 0.5, 0.2))))
def regtether(case, pts): return _ref_cfg(case, pts, _cfg(reg=dict(tether=0.01)))
def noid(case, pts): return _ref_cfg(case, pts, _cfg(identity=None))
def r3(case, pts): return _ref_cfg(case, pts, _cfg(reg=dict(stiffness=(20.0, 2.0, 0.5))))
def r2(case, pts): return _ref_cfg(case, pts, _cfg(reg=dict(stiffness=(5.0, 0.5))))
import toporig_cli.prior.refine as _RF
_DET0 = _RF.DETECTED.copy()
_EYES = np.r_[RIGHT_EYE_RING, LEFT_EYE_RING]
def ref_eyes(case, pts):
    _RF.DETECTED = np.setdiff1d(_DET0, _EYES)
    try:
        return _RF.refine_points(case.vertices, case.faces, pts)[0]
    finally:
        _RF.DETECTED = _DET0
