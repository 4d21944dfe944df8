"""Which blink targets, as `toporig rig` ships them, fold or tear their head (`eval`'s
folded/torn test: more than 0.5% of the moving faces flipped, or an edge stretched past 3x).

    python benchmarks/blink_tears.py OUT.json examples/head.glb examples/cartoon.glb /tmp/eval_heads/*.obj
"""
import sys, json, numpy as np
from pathlib import Path
from toporig_cli.io import load_asset
from toporig_cli.rig.pipeline import RigOptions, rig_asset
from toporig_cli.eval.metrics import folded_or_torn, mm_scale
out = {}
for p in sys.argv[2:]:
    res = rig_asset(load_asset(p), None, RigOptions(controls=("eyeBlink_L", "eyeBlink_R")))
    m = res.welded; sc = mm_scale(res.landmarks.head_height)
    row = {}
    for n in ("eyeBlink_L", "eyeBlink_R"):
        d = res.deltas[res.names.index(n)]
        row[n] = folded_or_torn(m.vertices, m.faces, d, sc)
    out[Path(p).name] = row
    print(Path(p).name, row, flush=True)
json.dump(out, open(sys.argv[1], "w"), indent=1, default=lambda x: x if not hasattr(x, "item") else x.item())
