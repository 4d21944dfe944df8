"""Write a reference rig from a built data-set sample, for `toporig eval --reference`.

The sample's neutral becomes a GLB whose morph targets are the sample's own supervised targets,
named with ARKit names (plus one unknown name, ``myCustomShape``, to show it is reported).
The GLB is a derivative of ICT FaceKit meshes: keep it out of the repository.

    python benchmarks/reference_from_sample.py --data DIR --sample 000017_transfer --out ref.glb
    toporig eval --reference ref.glb --weights W --out results/reference
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from toporig_cli import controls as ctl
from toporig_cli.core.asset import Asset, Primitive
from toporig_cli.data.dataset import DataDir
from toporig_cli.export.gltf import write_gltf


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--sample", required=True, help="sample id, e.g. 000017_transfer")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    data = DataDir(args.data)
    s = data.load(args.sample)
    rows = np.flatnonzero(s.control_mask)
    names = [ctl.BY_NAME[data.controls[k]].arkit for k in rows] + ["myCustomShape"]
    deltas = np.concatenate([s.deltas[rows].astype(np.float64),
                             np.zeros((1, len(s.vertices), 3))])
    asset = Asset(path=args.out.with_suffix(".src.obj"), format="obj",
                  primitives=[Primitive(positions=s.vertices.astype(np.float64),
                                        triangles=s.faces.astype(np.int64))])
    write_gltf(asset, [deltas], names, args.out, normals=False)
    print(f"{args.out}: {len(names)} targets on {len(s.vertices)} vertices")


if __name__ == "__main__":
    main()
