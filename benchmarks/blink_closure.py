"""How far the blinks close: projected eyelid-gap closure of weights against the known targets.

    python benchmarks/blink_closure.py --data data_cache/build1_lo --split val --limit 12 \
        --weights stage1.safetensors stage2.safetensors [--out blink.json]

Corrective weights (``--model toporig``) run on the prior of each mesh, computed as
``toporig rig`` does; the bundled untrained ones measure the prior itself.

For each mesh of the split with reliable targets, the stage-2 image pairs are rendered
(``data.image_pairs``), the eyelid landmarks are detected and lifted onto the lids exactly as
stage 2 does, and for eyeBlink_L/R the fraction of each lid pair's projected gap that closes
(1 = shut) is measured for each weights file and for the mesh's own target, over the lid pairs
whose anchors the target closes (``image_targets.MIN_KNOWN_CLOSURE``). Also prints each
weights' mesh MAE on the two blink controls (mm at 240 mm head height, mask > 0.01 mm).
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np
import torch


def main() -> None:
    from toporig_cli.controls import BLINKS, LEARNED
    from toporig_cli.data.dataset import DataDir
    from toporig_cli.data.image_pairs import RELIABLE_TARGETS, coarsened_source, write_rendered_pairs
    from toporig_cli.eval.metrics import pair_error, summarize
    from toporig_cli.model.checkpoint import load_weights
    from toporig_cli.train.config import TrainConfig
    from toporig_cli.train.image_targets import MIN_KNOWN_CLOSURE, lid_closure, mesh_images
    from toporig_cli.train.loop import predict_rows
    from toporig_cli.train.samples import training_mesh

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--weights", type=Path, nargs="+", required=True)
    ap.add_argument("--split", default="val")
    ap.add_argument("--limit", type=int, default=12)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    torch.set_num_threads(1)
    data = DataDir(args.data)
    records = [r for r in data.records_for(args.split)
               if r.get("targets", "ict" if r["stream"] == "ict" else "transfer") in RELIABLE_TARGETS]
    records = records[: args.limit]
    nets = [load_weights(w)[0].eval() for w in args.weights]
    cfg = TrainConfig(data=args.data, out=Path("."))
    rows = np.array([LEARNED.index(b) for b in BLINKS])
    closure: dict[str, list[float]] = {"reference": [], **{str(w): [] for w in args.weights}}
    errors: dict[str, list] = {str(w): [] for w in args.weights}
    with tempfile.TemporaryDirectory() as tmp:
        write_rendered_pairs(data, Path(tmp), records, controls=(),
                             reference=coarsened_source(data))
        for rec in records:
            sample = data.load(rec)
            mesh = training_mesh(sample, data.controls,
                                 prior=any(n.corrective for n in nets))
            images = mesh_images(mesh, sample, Path(tmp) / rec["id"])
            if images is None:
                continue
            preds = {str(w): predict_rows(net, mesh, rows, cfg) for w, net in zip(args.weights, nets)}

            def closes(delta: np.ndarray) -> np.ndarray:
                return lid_closure(delta, mesh.faces, images.to_camera, images.eyelid_cam,
                                   images.focal, images.aspect, images.eyelid_face,
                                   images.eyelid_bary)

            for i, (r, name) in enumerate(zip(rows, BLINKS)):
                ref = mesh.targets[r].astype(np.float64)
                for w, pred in preds.items():
                    errors[w].append(pair_error(pred[i], ref, mesh.mm))
                side = slice(0, 5) if name.endswith("_R") else slice(5, 10)
                known = closes(ref)[side]
                ok = known > MIN_KNOWN_CLOSURE
                if not ok.any():
                    continue
                closure["reference"].append(float(known[ok].mean()))
                for w, pred in preds.items():
                    closure[w].append(float(closes(pred[i])[side][ok].mean()))
    result = {"split": args.split, "meshes": len(records), "blinks": len(closure["reference"]),
              "closure": {k: float(np.mean(v)) if v else None for k, v in closure.items()},
              "blink_mae": {k: summarize(v) for k, v in errors.items()}}
    for k, v in result["closure"].items():
        mae = result["blink_mae"].get(k)
        extra = f"  blink MAE {mae['mae_mm']:.3f} mm, Q95 {mae['q95_mm']:.2f} mm" if mae else ""
        print(f"{k}: mean projected lid-gap closure {v:.3f}{extra}")
    if args.out:
        args.out.write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
