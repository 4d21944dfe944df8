"""The folded/torn count per method on heads, as `eval --heads` predicts them (its folded/torn
column now gives the same share). Usage: python torn_by_method.py OUT.json HEAD..."""
import sys, json
from pathlib import Path
from toporig_cli.eval.heads import load_head
from toporig_cli.eval.baselines import make_methods
from toporig_cli.eval.metrics import folded_or_torn, mm_scale
from toporig_cli.controls import LEARNED
methods = make_methods(("toporig", "transfer", "rbf", "prior"), ict_path=Path("/work/shared/ict-facekit"))
ctl = tuple(LEARNED)
out = {}
for p in sys.argv[2:]:
    head, neutral = load_head(Path(p))
    s = mm_scale(neutral.landmarks.head_height)
    row = {}
    for m in methods:
        d = m.predict(head, ctl)
        row[m.name] = [c for i, c in enumerate(ctl) if folded_or_torn(head.vertices, head.faces, d[i], s)]
    out[Path(p).name] = row
    print(Path(p).name, {k: len(v) for k, v in row.items()}, flush=True)
json.dump(out, open(sys.argv[1], "w"), indent=1)
tot = {m.name: sum(len(r[m.name]) for r in out.values()) for m in methods}
print("total", tot, "of", len(ctl) * len(out))
