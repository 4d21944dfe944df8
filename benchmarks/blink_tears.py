"""Which blink targets, as ``toporig rig`` ships them, fold or tear their head (``eval``'s
folded/torn test: more than 0.5% of the moving faces flipped, or an edge stretched past 3x).

    python benchmarks/blink_tears.py OUT.json examples/head.glb examples/cartoon.glb /tmp/eval_heads/*.obj
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def main() -> None:
    from toporig_cli.eval.metrics import folded_or_torn, mm_scale
    from toporig_cli.io import load_asset
    from toporig_cli.rig.pipeline import RigOptions, rig_asset

    out_path, heads = Path(sys.argv[1]), sys.argv[2:]
    out = {}
    for path in heads:
        res = rig_asset(load_asset(path), None,
                        RigOptions(controls=("eyeBlink_L", "eyeBlink_R")))
        mesh, scale = res.welded, mm_scale(res.landmarks.head_height)
        out[Path(path).name] = row = {
            name: bool(folded_or_torn(mesh.vertices, mesh.faces,
                                      res.deltas[res.names.index(name)], scale))
            for name in ("eyeBlink_L", "eyeBlink_R")}
        print(Path(path).name, row, flush=True)
    out_path.write_text(json.dumps(out, indent=1))
    print(f"{sum(sum(r.values()) for r in out.values())} of {2 * len(out)} blinks fold or tear")


if __name__ == "__main__":
    main()
