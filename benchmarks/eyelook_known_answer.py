"""The 8 eyeLook targets against a known answer: ICT identities remeshed by the data pipeline.

    python benchmarks/eyelook_known_answer.py --ict ../shared/ict-facekit [--heads 3]
                                              [--out benchmarks/results/eyelook_known_answer.json]

Each head is a random ICT identity (face/head region and eyeballs) remeshed isotropically in a
mouth-open pose with every new vertex's ICT surface point known (``provenance_remesh``, as
``toporig data build`` does), so ICT's own eyeLook shapes are carried onto it exactly. ICT's
eyeLook shapes are lid motion at a 25 deg gaze (``rig.lid_follow.ICT_EYELOOK_DEG``), so the rig
runs with ``--gaze-max-deg 25``: once with ``--gaze rigid`` (eyeballs only, the rig before lid
follow) and once with the default ``--gaze follow``. Errors: mm at a 240 mm head height over
vertices whose reference moves > 0.01 mm (the eyeballs, which ICT keeps still, are outside that
mask), mean over heads and the 8 controls; zero displacement beside.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def remeshed_identity(model, seed: int, vertices: int = 12_000):
    """(V, 3) cm vertices, (F, 3) faces and (8, V, 3) exact ICT eyeLook deltas of one
    remeshed random identity."""
    from toporig_cli.controls import GAZE, ICT_NAMES
    from toporig_cli.data import identities as idn
    from toporig_cli.data.remesh import RemeshSpec
    from toporig_cli.data.transfer import barycentric_truth, provenance_remesh
    from toporig_cli.data.variants import GROUP_ID
    from toporig_cli.prior.fit import FIT_REGION

    rng = np.random.default_rng(seed)
    person = idn.sample_identity(model, rng, coeff_scale=1.0, warp_prob=0.0)
    lo, hi = model.ranges["eyeballs"]
    ids = np.concatenate([np.arange(FIT_REGION[1] + 1), np.arange(lo, hi + 1)])
    remap = np.full(len(model.neutral), -1)
    remap[ids] = np.arange(len(ids))
    tris = remap[model.triangles]
    tris = tris[(tris >= 0).all(1)]
    groups = np.where(ids > FIT_REGION[1], GROUP_ID["eyeballs"], GROUP_ID["skin"])
    jaw = 0.5 * person.deltas[ICT_NAMES.index("jawOpen")][ids].astype(np.float64)
    nv, nf, face, bary = provenance_remesh(person.neutral[ids], tris, groups, jaw,
                                           RemeshSpec("isotropic", vertices))
    gaze = [ICT_NAMES.index(g) for g in GAZE]
    ref = barycentric_truth(person.deltas[gaze][:, ids], tris, face, bary)
    return nv, nf, ref


def rig_gaze(vertices: np.ndarray, faces: np.ndarray, mode: str) -> np.ndarray:
    """(8, V, 3) eyeLook targets of ``toporig rig`` (ICT names, no mouth) on a welded head."""
    from toporig_cli.controls import GAZE
    from toporig_cli.core.asset import Asset, Primitive
    from toporig_cli.rig.pipeline import RigOptions, rig_asset

    asset = Asset(path=Path("known.obj"), format="obj",
                  primitives=[Primitive(positions=vertices, triangles=faces)])
    opts = RigOptions(controls=GAZE, mouth=False, gaze_mode=mode,
                      gaze_max_deg={k: 25.0 for k in ("up", "down", "in", "out")},
                      up=np.array([0.0, 1.0, 0.0]), forward=np.array([0.0, 0.0, 1.0]))
    res = rig_asset(asset, options=opts)
    order = [res.names.index(g) for g in GAZE]
    return res.welded.scatter(res.deltas[order])[0]


def main() -> None:
    from toporig_cli.controls import GAZE
    from toporig_cli.data.ict import load_ict
    from toporig_cli.eval.metrics import pair_error, summarize

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ict", default=None)
    ap.add_argument("--heads", type=int, default=3)
    ap.add_argument("--seed", type=int, default=100)
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    model = load_ict(a.ict)
    errors: dict[str, list] = {"rigid": [], "follow": [], "zero": []}
    per_control: dict[str, dict[str, list]] = {g: {k: [] for k in errors} for g in GAZE}
    t0 = time.perf_counter()
    for h in range(a.heads):
        v, f, ref = remeshed_identity(model, a.seed + h)
        scale = 240.0 / np.ptp(v[:, 1])
        preds = {m: rig_gaze(v, f, m) for m in ("rigid", "follow")}
        preds["zero"] = np.zeros_like(ref)
        for k, g in enumerate(GAZE):
            for m, p in preds.items():
                e = pair_error(p[k].astype(np.float64), ref[k], scale)
                errors[m].append(e)
                per_control[g][m].append(e)
        print(f"head {h}: {len(v)} vertices, " + ", ".join(
            f"{m} {summarize(errors[m][-8:])['mae_mm']:.3f}" for m in errors))
    result = {"heads": a.heads, "seconds": round(time.perf_counter() - t0, 1),
              "summary": {m: summarize(v) for m, v in errors.items()},
              "per_control": {g: {m: summarize(v) for m, v in d.items()}
                              for g, d in per_control.items()}}
    s = result["summary"]
    for m in errors:
        print(f"{m:7s} MAE {s[m]['mae_mm']:.3f} mm  Q95 {s[m]['q95_mm']:.3f} mm")
    print(f"follow / rigid: MAE {s['follow']['mae_mm'] / s['rigid']['mae_mm']:.2f}x, "
          f"Q95 {s['follow']['q95_mm'] / s['rigid']['q95_mm']:.2f}x  [target <= 0.3x]")
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
