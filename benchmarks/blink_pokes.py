"""Does the eye show through the lid during a blink, and does the blink close? Per eye of each
head, at blink weights 0, 0.25, 0.5, 0.75 and 1, front view (256 px, framed on the eye): the
pixels whose first hit is the eye ("visible"; at full weight, what the shut lids leave open),
and those of them with lid skin less than 0.3 eyeball radii behind ("pokes": the eye coming
through the lid; at weight 0 the lid margin tucked against the eye, by design); and the blink's
eyeball recess.

    python benchmarks/blink_pokes.py examples/cartoon.glb examples/head.glb --out pokes.json

``tests/test_blinks.py`` asserts the cartoon's counts at half and three-quarter weight.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

WEIGHTS = (0.0, 0.25, 0.5, 0.75, 1.0)


def eye_pokes(path: Path) -> dict[str, dict]:
    """{side: {"recess": radii, "visible": [pixels per weight], "pokes": [pixels per weight]}}
    of one head's rig."""
    from toporig_cli.eval.lid_closure import eye_rays, first_hits
    from toporig_cli.io import load_asset
    from toporig_cli.landmarks.render import RayTarget
    from toporig_cli.rig.eyes import find_eyes
    from toporig_cli.rig.pipeline import RigOptions, rig_asset

    res = rig_asset(load_asset(path), None, RigOptions(controls=("eyeBlink_L", "eyeBlink_R")))
    mesh, lm = res.welded, res.landmarks
    v, f = mesh.vertices, mesh.faces
    recess = {e["side"]: e.get("blink_recess", 0.0) for e in res.info["eyes"]}
    out = {}
    for eye in find_eyes(mesh, lm):
        origins, dirs = eye_rays(v, lm, eye)
        delta = res.deltas[res.names.index("eyeBlink" + eye.suffix)]
        pokes, visible = [], []
        for w in WEIGHTS:
            moved, eye_face, face, hit = first_hits(v, f, eye, delta, w, origins, dirs)
            on = face >= 0
            on[on] = eye_face[face[on]]
            visible.append(int(on.sum()))
            skin, _, behind = RayTarget(moved, f[~eye_face]).intersect(
                hit[on] + 1e-4 * eye.radius * dirs[on], dirs[on])
            near = np.linalg.norm(behind - hit[on], axis=1) < 0.3 * eye.radius
            pokes.append(int(((skin >= 0) & near).sum()))
        out[eye.side] = {"recess": round(float(recess.get(eye.side, 0.0)), 3), "visible": visible,
                         "pokes": pokes}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("heads", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, help="write the counts as JSON")
    args = ap.parse_args()
    record = {}
    for path in args.heads:
        for side, row in eye_pokes(path).items():
            record[f"{path.name} {side}"] = row
            print(f"{path.name:14s} {side:5s} recess {row['recess']:.3f} r  at weights "
                  f"{', '.join(map(str, WEIGHTS))}: visible {row['visible']}, pokes "
                  f"{row['pokes']}", flush=True)
    if args.out:
        args.out.write_text(json.dumps({"weights": WEIGHTS, "eyes": record}, indent=1))


if __name__ == "__main__":
    main()
