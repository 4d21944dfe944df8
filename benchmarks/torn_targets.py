"""Which targets, as ``toporig rig`` ships them, fold or tear their head (``eval``'s folded/torn
test: more than 0.5% of the moving faces flipped, or an edge stretched past 3x), over all 53.

    python benchmarks/torn_targets.py OUT.json examples/head.glb examples/cartoon.glb /tmp/eval_heads/*.obj

``benchmarks/blink_tears.py`` does the same for the two blinks only, rigging nothing else.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def main(controls: tuple[str, ...] | None = None) -> None:
    """Rig each head of the command line (only ``controls``, when given) and write the names of
    its targets that fold or tear."""
    from toporig_cli.eval.metrics import folded_or_torn, mm_scale
    from toporig_cli.io import load_asset
    from toporig_cli.rig.pipeline import RigOptions, rig_asset

    out_path, heads = Path(sys.argv[1]), sys.argv[2:]
    out, total = {}, 0
    for path in heads:
        res = rig_asset(load_asset(path), None,
                        RigOptions(controls=controls) if controls else None)
        mesh, scale = res.welded, mm_scale(res.landmarks.head_height)
        torn = [name for i, name in enumerate(res.names)
                if folded_or_torn(mesh.vertices, mesh.faces, res.deltas[i], scale)]
        out[Path(path).name] = torn
        total += len(res.names)
        print(Path(path).name, len(torn), torn, flush=True)
    out_path.write_text(json.dumps(out, indent=1))
    print(f"{sum(len(t) for t in out.values())} of {total} targets fold or tear")


if __name__ == "__main__":
    main()
