"""Model speed and memory: seconds per training step, and inference of all 45 learned AUs on
10k-, 50k- and 200k-vertex heads (targets: 50k in <= 5 s on 2 cores), plus peak memory at 1M
vertices (target <= 4 GB, AU-chunked).

Heads are UV spheres squashed into a head-like ellipsoid with random
landmarks: the network's cost depends on vertex count and width, not on the shape.

    python benchmarks/bench_model.py [--weights W] [--sizes 10000,50000,200000] [--big 1000000]
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import time

import numpy as np


def head(num_vertices: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    import trimesh

    side = int(np.sqrt(num_vertices / 2))  # a [side, side] UV sphere has ~2 side^2 vertices
    mesh = trimesh.creation.uv_sphere(count=[side, side])
    v = mesh.vertices * np.array([8.0, 11.0, 9.0])
    f = mesh.faces
    lmk = v[np.random.default_rng(0).choice(len(v), 478, replace=False)]
    return v, f, lmk


def load_net(weights: str | None):
    from toporig_cli.model.checkpoint import load_weights
    from toporig_cli.model.network import NetworkConfig, TopoRigNet

    try:
        return load_weights(weights)[0]
    except Exception as exc:  # noqa: BLE001 - a benchmark falls back to an untrained network
        print(f"(no weights: {exc}; using an untrained width-64 network)")
        return TopoRigNet(NetworkConfig(width=64, global_width=64, cond_width=64))


def inference(weights: str | None, sizes: list[int]) -> None:
    from toporig_cli.controls import LEARNED
    from toporig_cli.model.inputs import mesh_inputs
    from toporig_cli.rig.predict import predict_displacements

    net = load_net(weights)
    print(f"network width {net.cfg.width}")
    print("| vertices | features s | 45 AUs s | total s |")
    print("|---:|---:|---:|---:|")
    for n in sizes:
        v, f, lmk = head(n)
        t0 = time.perf_counter()
        inp = mesh_inputs(v, f, lmk)
        t1 = time.perf_counter()
        predict_displacements(net, v, f, lmk, (0, 1, 0), (0, 0, 1), LEARNED, inputs=inp)
        t2 = time.perf_counter()
        print(f"| {len(v)} | {t1 - t0:.2f} | {t2 - t1:.2f} | {t2 - t0:.2f} |", flush=True)


def training_step(weights: str | None) -> None:
    import torch

    from toporig_cli.train.losses import mesh_loss

    net = load_net(weights).train()
    opt = torch.optim.AdamW(net.parameters(), lr=1e-4)
    from toporig_cli.model.inputs import mesh_inputs

    for n, b in ((3000, 16), (12000, 4)):  # the shipped run's 2k-5k meshes x 16 AUs
        v, f, lmk = head(n)
        inp = mesh_inputs(v, f, lmk)
        target = torch.randn(b, len(v), 3) * 1e-3
        neutral = torch.from_numpy(inp.normalized.astype(np.float32))
        edges, faces = torch.from_numpy(inp.edges), torch.from_numpy(f.astype(np.int64))
        times = []
        for _ in range(4):
            t = time.perf_counter()
            pred = net(inp.z, inp.adjacency, torch.eye(53)[:b])
            loss = mesh_loss(pred, target, neutral, edges, faces, torch.arange(100)).total
            opt.zero_grad()
            loss.backward()
            opt.step()
            times.append(time.perf_counter() - t)
        print(f"training step: {len(v)} vertices x {b} AUs: {np.median(times[1:]):.2f} s")


def peak_memory(weights: str | None, n: int) -> None:
    """Runs in a child so the peak RSS is this size's alone."""
    code = (f"import sys; sys.argv=['x']; sys.path.insert(0, 'benchmarks'); import bench_model as b; "
            f"b.inference({weights!r}, [{n}]); import resource; "
            f"print('peak RSS GB', round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6, 2))")
    subprocess.run([sys.executable, "-c", code], check=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", default=None)
    ap.add_argument("--sizes", default="10000,50000,200000")
    ap.add_argument("--big", type=int, default=1_000_000)
    args = ap.parse_args()
    training_step(args.weights)
    inference(args.weights, [int(s) for s in args.sizes.split(",")])
    if args.big:
        peak_memory(args.weights, args.big)
    print("this process peak RSS GB",
          round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6, 2))


if __name__ == "__main__":
    main()
