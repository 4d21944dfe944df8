"""Shading error of the prior, the corrected prior (``toporig``), transfer and rbf on built val
samples: the mean angle between the moved surface's vertex normals and the reference's, over
the vertices the reference moves more than 0.1 mm (240 mm head height), with the position MAE
on the same vertices. What a render shows is the normals; the displacement MAE does not see them.

    python benchmarks/normal_error.py --data data_cache/build1 --limit 4 --ict ../shared/ict-facekit
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import numpy as np

MOVING_MM = 0.1


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--limit", type=int, default=4, help="val identities")
    ap.add_argument("--ict", type=Path, default=None)
    ap.add_argument("--controls", default=None, help="comma-separated (default: all 45)")
    args = ap.parse_args()

    from toporig_cli import controls as ctl
    from toporig_cli.core.geometry import vertex_normals
    from toporig_cli.data.dataset import DataDir
    from toporig_cli.eval.baselines import make_methods
    from toporig_cli.eval.protocol import sample_head, split_records
    from toporig_cli.model.correction import corrected_deltas, load_correction
    from toporig_cli.prior.expressions import transfer_expressions

    controls = tuple(args.controls.split(",")) if args.controls else ctl.LEARNED
    data = DataDir(args.data)
    transfer, rbf = make_methods(("transfer", "rbf"), ict_path=args.ict)
    angle: dict = defaultdict(list)
    mae: dict = defaultdict(list)
    for record in split_records(data, "val", args.limit):
        s = data.load(record)
        head = sample_head(s)
        v = s.vertices.astype(np.float64)
        prior = transfer_expressions(v, s.faces, head.landmarks, controls)
        methods = {"prior": prior.deltas, "toporig": corrected_deltas(prior, load_correction()),
                   "transfer": transfer.predict(head, controls), "rbf": rbf.predict(head, controls)}
        for j, c in enumerate(controls):
            k = ctl.LEARNED.index(c)
            if not s.control_mask[k]:
                continue
            ref = s.deltas[k].astype(np.float64)
            moving = np.linalg.norm(ref, axis=1) * s.mm_scale > MOVING_MM
            n_ref = vertex_normals(v + ref, s.faces)[moving]
            for name, d in methods.items():
                n = vertex_normals(v + d[j], s.faces)[moving]
                cos = np.clip(np.einsum("vc,vc->v", n_ref, n), -1.0, 1.0)
                angle[name, c].append(float(np.degrees(np.arccos(cos)).mean()))
                mae[name, c].append(float(np.abs(d[j][moving] - ref[moving]).mean() * s.mm_scale))
        print(s.id, flush=True)
    names = ("prior", "toporig", "transfer", "rbf")
    print("\n| control | " + " | ".join(f"{m} deg | {m} mm" for m in names) + " |")
    print("|---|" + "---:|---:|" * len(names))
    for c in controls:
        if angle["prior", c]:
            print(f"| {c} | " + " | ".join(f"{np.mean(angle[m, c]):.3f} | {np.mean(mae[m, c]):.4f}"
                                          for m in names) + " |")
    print("| mean | " + " | ".join(
        f"{np.mean([np.mean(angle[m, c]) for c in controls if angle[m, c]]):.3f} | "
        f"{np.mean([np.mean(mae[m, c]) for c in controls if mae[m, c]]):.4f}" for m in names) + " |")


if __name__ == "__main__":
    main()
