"""How well the prior, the corrected prior (``toporig``) and ICT's own targets read to the check's
classifier: passes and mean rise per control (``eval.check``'s rule), the same renders for all.

On unrigged heads (``--heads FOLDER`` of OBJ files, e.g. from ``make_eval_heads.py``) it
compares the prior with and without the bundled correction; on built val samples (``--data``)
it adds the reference (ICT's own target, the known answer) and the classical fit-and-transfer.

    python benchmarks/readability.py --heads /tmp/eval_heads --controls browOuterUp_L,browOuterUp_R
    python benchmarks/readability.py --data data_cache/build1 --limit 8 --ict ../shared/ict-facekit
    python benchmarks/readability.py --heads /tmp/eval_heads --controls all \
        --prior-config smooth=1 --prior-config smoothing=1.0
"""

from __future__ import annotations

import argparse
import tempfile
from collections import defaultdict
from dataclasses import replace
from pathlib import Path

import numpy as np

BROWS = "browDown_L,browDown_R,browInnerUp_L,browInnerUp_R,browOuterUp_L,browOuterUp_R"


CORRECTIONS: list[Path] = []
"""Other correction files to compare (``--correction``), each a variant of its own."""
PRIOR_CONFIGS: dict[str, dict] = {}
"""Other prior settings to compare (``--prior-config``), each with the bundled correction."""


def prior_config_arg(text: str) -> tuple[str, dict]:
    """``smooth=1,smoothing=1.0`` -> (that text, {"smooth": 1, "smoothing": 1.0}): fields of
    ``PriorConfig`` with int / float / bool values."""
    from dataclasses import fields

    from toporig_cli.prior.expressions import PriorConfig

    kinds = {f.name: type(getattr(PriorConfig(), f.name)) for f in fields(PriorConfig)}
    out = {}
    for item in text.split(","):
        key, _, value = item.partition("=")
        if kinds.get(key) not in (int, float, bool):
            raise argparse.ArgumentTypeError(f"{key!r} is not a numeric PriorConfig field")
        out[key] = value.lower() in ("1", "true") if kinds[key] is bool else kinds[key](value)
    return text, out


def _variants(head, controls, extra=None) -> dict[str, np.ndarray]:
    from toporig_cli.model.correction import corrected_deltas, load_correction
    from toporig_cli.prior.expressions import PriorConfig, transfer_expressions

    prior = transfer_expressions(head.vertices, head.faces, head.landmarks, controls)
    out = {"prior": prior.deltas, "toporig": corrected_deltas(prior, load_correction())}
    for path in CORRECTIONS:
        out[path.stem] = corrected_deltas(prior, load_correction(path))
    for name, settings in PRIOR_CONFIGS.items():
        other = transfer_expressions(head.vertices, head.faces, head.landmarks, controls,
                                     config=PriorConfig(**settings))
        out[name] = corrected_deltas(other, load_correction())
    out.update(extra or {})
    return out


def _heads(args, controls):
    from toporig_cli.eval.heads import load_head

    for path in sorted(Path(args.heads).glob("*.obj")):
        head, neutral = load_head(path)
        yield path.name, neutral, _variants(head, controls)


def _samples(args, controls):
    import trimesh
    from scipy.spatial import cKDTree

    from toporig_cli import controls as ctl
    from toporig_cli.data.dataset import DataDir
    from toporig_cli.eval.baselines import make_methods
    from toporig_cli.eval.heads import load_head
    from toporig_cli.eval.protocol import split_records

    data = DataDir(args.data)
    transfer = make_methods(("transfer",), ict_path=args.ict)[0]
    rows = [ctl.LEARNED.index(c) for c in controls]
    with tempfile.TemporaryDirectory() as tmp:
        for record in split_records(data, "val", args.limit):
            s = data.load(record)
            if not s.control_mask[rows].all():
                continue
            path = Path(tmp) / f"{s.id}.obj"  # read back as an asset, as eval --heads reads
            trimesh.Trimesh(s.vertices, s.faces, process=False).export(path)
            head, neutral = load_head(path)
            _, order = cKDTree(s.vertices).query(head.vertices)  # the loader's vertex order
            yield s.id, neutral, _variants(head, controls, {
                "reference": s.deltas[rows][:, order], "transfer": transfer.predict(head, controls)})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--heads", type=Path, help="folder of unrigged OBJ heads")
    src.add_argument("--data", type=Path, help="built data set (its val split)")
    ap.add_argument("--limit", type=int, default=8, help="val identities (--data)")
    ap.add_argument("--ict", type=Path, default=None, help="ICT FaceKit (--data: transfer)")
    ap.add_argument("--controls", default=BROWS, help="comma-separated, or all (the 45)")
    ap.add_argument("--correction", type=Path, action="append", default=[],
                    help="another correction file to compare (repeatable)")
    ap.add_argument("--prior-config", type=prior_config_arg, action="append", default=[],
                    metavar="FIELD=VALUE[,...]",
                    help="toporig with other prior settings, e.g. smooth=1 (repeatable)")
    args = ap.parse_args()
    CORRECTIONS.extend(args.correction)
    PRIOR_CONFIGS.update(args.prior_config)

    from toporig_cli.eval.check import check_rig

    from toporig_cli.controls import LEARNED

    controls = LEARNED if args.controls == "all" else tuple(args.controls.split(","))
    passes: dict = defaultdict(int)
    rises: dict = defaultdict(list)
    names: list[str] = []
    for name, neutral, variants in (_heads if args.heads else _samples)(args, controls):
        names = list(variants)
        for key, deltas in variants.items():
            report = check_rig(replace(neutral, names=list(controls),
                                       deltas=np.asarray(deltas, np.float64)))
            for row in report.rows:
                passes[key, row.control] += row.status == "pass"
                if row.rise is not None:  # not checkable: no rise
                    rises[key, row.control].append(row.rise)
        print(name, "  ".join(f"{k} {sum(passes[k, c] for c in controls)}" for k in names),
              flush=True)
    print("\n| control | " + " | ".join(f"{k} passes | {k} rise" for k in names) + " |")
    print("|---|" + "---:|---:|" * len(names))
    for c in controls:
        print(f"| {c} | " + " | ".join(f"{passes[k, c]} | {np.mean(rises[k, c] or [0.0]):.3f}"
                                      for k in names) + " |")
    print("| all | " + " | ".join(f"{sum(passes[k, c] for c in controls)} | "
                                  f"{np.mean([np.mean(rises[k, c]) for c in controls if rises[k, c]]):.3f}"
                                  for k in names) + " |")


if __name__ == "__main__":
    main()
