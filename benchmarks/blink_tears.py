"""Which blink targets, as ``toporig rig`` ships them, fold or tear their head (``eval``'s
folded/torn test: more than 0.5% of the moving faces flipped, or an edge stretched past 3x).

    python benchmarks/blink_tears.py OUT.json examples/head.glb examples/cartoon.glb /tmp/eval_heads/*.obj

It writes {head: [blinks that fold or tear]} (``torn_targets.py`` with the blinks alone; runs
before session 12 wrote {head: {blink: bool}}).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from torn_targets import main  # noqa: E402

if __name__ == "__main__":
    main(("eyeBlink_L", "eyeBlink_R"))
