"""Unrigged hard-case heads for ``toporig eval --heads`` and batch ``toporig rig`` runs.

The detection suite's cases (``detection_cases.py``: ICT FaceKit PCA identities made into busts,
hats, hair caps, masks, eyeless sculpts, caricatures, low-poly heads, rotated ones...) are
remeshed (isotropic, or the op given; decimated classes stay as decimated) so no vertex order or
triangle of ICT survives, and written as OBJ files into a folder outside the project. They are
derived from ICT: never commit them.

Example (16 heads, about 12 s):
    python benchmarks/make_eval_heads.py /tmp/eval_heads --classes \
        axis-aligned,bust,hat,caricature,eyeless,mask,decimated,"hair cap" --per-class 2
    toporig eval --heads /tmp/eval_heads --methods toporig,prior,transfer,rbf --out results/
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from detection_cases import CLASSES, CaseMaker

KEEP_TOPOLOGY = ("decimated", "low-poly caricature turned")
"""Classes already remeshed by their own decimation."""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path, help="folder to write the OBJ heads into")
    ap.add_argument("--classes", default="axis-aligned,bust,hat,caricature,eyeless,mask,"
                    "decimated,hair cap", help=f"comma-separated, of: {', '.join(CLASSES)}")
    ap.add_argument("--per-class", type=int, default=2)
    ap.add_argument("--seed", type=int, default=2000, help="first identity seed")
    ap.add_argument("--op", default="isotropic", help="remesh op (data.remesh.OPS)")
    ap.add_argument("--ict", type=Path, default=None, help="ICT FaceKit folder (default: "
                    "$TOPORIG_ICT or ../shared/ict-facekit)")
    args = ap.parse_args()

    import trimesh

    from toporig_cli.data.anchors import ict_landmark_anchors
    from toporig_cli.data.ict import load_ict
    from toporig_cli.data.remesh import RemeshSpec, remesh

    classes = [c.strip() for c in args.classes.split(",") if c.strip()]
    unknown = [c for c in classes if c not in CLASSES]
    if unknown:
        sys.exit(f"unknown class(es) {', '.join(unknown)}; known: {', '.join(CLASSES)}")
    model = load_ict(args.ict)
    maker = CaseMaker(model, ict_landmark_anchors(model))
    args.out.mkdir(parents=True, exist_ok=True)
    for cls in classes:
        c = CLASSES.index(cls)
        for k in range(args.per_class):
            ident = args.seed + 37 * k + c
            case = maker.make(cls, ident, np.random.default_rng([ident, k, c]), k)
            v, f = case.vertices, case.faces
            if cls not in KEEP_TOPOLOGY:
                target = int(np.random.default_rng(ident).uniform(8000, 20000))
                v, f = remesh(v, f, RemeshSpec(args.op, target))
            path = args.out / f"{cls.replace(' ', '_')}_{ident}.obj"
            trimesh.Trimesh(v, f, process=False).export(path)
            print(f"{path.name}: {len(v)} vertices, {len(f)} faces", flush=True)


if __name__ == "__main__":
    main()
