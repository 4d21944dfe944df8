"""Training (App. B): stage 1 is mesh supervision from both streams; stage 2 (``stage2``)
starts from a stage-1 checkpoint and adds image supervision and refinement streams. AdamW,
clip 1, cosine LR; checkpoints are selected by mesh-only validation MAE in both stages.

Runs single-process or under ``torchrun`` (DDP; gloo on CPU, NCCL on CUDA) with nothing more
for the user to do. Checkpoints (safetensors, no pickle) every few minutes; ``resume`` picks up
from the last one after a kill.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from safetensors.torch import load_file, save_file

from toporig_cli.controls import BLINKS, ICT_NAMES
from toporig_cli.core.files import atomic_path, atomic_write_text
from toporig_cli.data.dataset import DataDir
from toporig_cli.errors import DataError
from toporig_cli.eval.metrics import PairError, pair_error, summarize
from toporig_cli.features.landmark_features import drop_landmarks
from toporig_cli.model.checkpoint import load_weights, save_weights
from toporig_cli.model.network import NetworkConfig, TopoRigNet, control_vectors
from toporig_cli.prior.expressions import CONFIDENCE_CHANNELS
from toporig_cli.train.config import TrainConfig
from toporig_cli.train.losses import mesh_loss
from toporig_cli.train.samples import TrainingMesh, training_mesh
from toporig_cli.train.stage2 import image_supervision, stage2_step_loss


def load_split(cfg: TrainConfig, data: DataDir, split: str,
               limit: int | None = None) -> list[TrainingMesh]:
    """Training meshes of one split, filtered by stream and (for train) by data fraction;
    ``limit`` keeps an evenly spread subset (validation)."""
    records = [r for r in data.records_for(split) if r["stream"] in cfg.streams]
    if split == "train" and cfg.data_fraction < 1.0:
        ids = sorted({r["identity"] for r in records})
        keep = set(ids[: max(1, int(round(len(ids) * cfg.data_fraction)))])
        records = [r for r in records if r["identity"] in keep]
    if limit is not None and len(records) > limit:
        records = [records[i] for i in np.linspace(0, len(records) - 1, limit).astype(int)]
    return [training_mesh(data.load(r), data.controls, cfg.landmarks, cfg.model == "toporig")
            for r in records]


def mesh_step_loss(net: torch.nn.Module, mesh: TrainingMesh, rows: np.ndarray,
                   rng: np.random.Generator, cfg: TrainConfig) -> tuple[torch.Tensor, dict]:
    """L_mesh of one mesh for the target rows ``rows``, with landmark dropout."""
    lmk = mesh.inputs.landmarks
    lmk = drop_landmarks(lmk, rng) if lmk is not None else None
    z = mesh.features(lmk, cfg.fourier).to(cfg.device)
    adj = mesh.inputs.adjacency.to(cfg.device)
    pred = net(z, adj, control_vectors(mesh.controls[rows], cfg.device),
               mesh.prior_input(rows, cfg.device))
    target = torch.from_numpy(mesh.targets[rows].astype(np.float32)).to(cfg.device)
    neutral = torch.from_numpy(mesh.inputs.normalized.astype(np.float32)).to(cfg.device)
    loss = mesh_loss(pred, target, neutral, torch.from_numpy(mesh.inputs.edges).to(cfg.device),
                     torch.from_numpy(mesh.faces).to(cfg.device),
                     torch.from_numpy(mesh.landmark_vertices).to(cfg.device))
    return loss.total, {**loss.items(), "B": len(rows)}


@torch.no_grad()
def predict_rows(net: TopoRigNet, mesh: TrainingMesh, rows: np.ndarray, cfg: TrainConfig) -> np.ndarray:
    """(len(rows), V, 3) normalized predictions, AU-chunked to stay within the vertex budget."""
    z = mesh.features(mesh.inputs.landmarks, cfg.fourier).to(cfg.device)
    adj = mesh.inputs.adjacency.to(cfg.device)
    encoded = net.encode(z, adj)
    chunk = max(1, cfg.vertex_budget // mesh.num_vertices)
    out = [net.decode(encoded, adj, control_vectors(mesh.controls[rows[i:i + chunk]], cfg.device),
                      mesh.prior_input(rows[i:i + chunk], cfg.device)).cpu().numpy()
           for i in range(0, len(rows), chunk)]
    return np.concatenate(out)


def blink_closure(mesh: TrainingMesh, row: int, delta: np.ndarray) -> float | None:
    """Fraction of the 3D lid gap a blink displacement (V, 3) closes, mean over the blinking
    eye's 5 lid pairs (1 = fully closed); None without its lid vertices."""
    pairs = mesh.lid_vertices[:5] if ICT_NAMES[mesh.controls[row]].endswith("_R") else \
        mesh.lid_vertices[5:]
    if (pairs < 0).any():
        return None
    x = mesh.inputs.normalized
    g0 = np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1)
    moved = x + delta
    g1 = np.linalg.norm(moved[pairs[:, 0]] - moved[pairs[:, 1]], axis=1)
    open_ = g0 > 1e-4  # a pair snapped to one vertex has no gap to close
    return float(np.mean(1.0 - g1[open_] / g0[open_])) if open_.any() else None


def validate(net: TopoRigNet, meshes: list[TrainingMesh], cfg: TrainConfig) -> dict:
    """MAE / Q95 in mm (240 mm heads, > 0.01 mm mask) per stream, with zero displacement
    beside (and the prior alone, the corrective network's step 0), and the mean blink closure
    of model, prior and reference ("blink_closure")."""
    net.eval()
    by_stream: dict[str, dict[str, list[PairError]]] = {}
    closure: dict[str, list[float]] = {"model": [], "reference": [], "prior": []}
    for mesh in meshes:
        rows = np.flatnonzero(mesh.supervised)
        pred = predict_rows(net, mesh, rows, cfg)
        prior = mesh.prior_rows(rows) if mesh.prior is not None else None
        acc = by_stream.setdefault(mesh.stream, {"model": [], "zero": [], "prior": []})
        for i, (r, p) in enumerate(zip(rows, pred)):
            ref = mesh.targets[r].astype(np.float64)
            acc["model"].append(pair_error(p, ref, mesh.mm))
            acc["zero"].append(pair_error(np.zeros_like(ref), ref, mesh.mm))
            if prior is not None:
                acc["prior"].append(pair_error(prior[i], ref, mesh.mm))
            if ICT_NAMES[mesh.controls[r]] in BLINKS:
                c_model, c_ref = blink_closure(mesh, r, p), blink_closure(mesh, r, ref)
                if c_model is not None:
                    closure["model"].append(c_model)
                    closure["reference"].append(c_ref)
                    if prior is not None:
                        closure["prior"].append(blink_closure(mesh, r, prior[i]))
    net.train()
    kinds = ("model", "zero", "prior") if any(v["prior"] for v in by_stream.values()) else \
        ("model", "zero")
    out = {s: {k: summarize(v[k]) for k in kinds} for s, v in by_stream.items()}
    out["all"] = {k: summarize([e for v in by_stream.values() for e in v[k]]) for k in kinds}
    if closure["model"]:
        out["blink_closure"] = {k: float(np.mean(v)) for k, v in closure.items() if v}
    return out


def beats_prior(metrics: dict) -> bool:
    """Whether a corrective network's validation beats the prior alone on every stream (MAE
    and Q95); True when there is no prior to beat."""
    streams = [s for s, v in metrics.items() if isinstance(v, dict) and "prior" in v
               and isinstance(v["model"], dict)]
    return all(metrics[s]["model"]["mae_mm"] <= metrics[s]["prior"]["mae_mm"]
               and metrics[s]["model"]["q95_mm"] <= metrics[s]["prior"]["q95_mm"]
               for s in streams)


def cosine_lr(progress: float, lr: float, lr_min: float) -> float:
    """Cosine decay from ``lr`` to ``lr_min`` over training progress in [0, 1]."""
    return lr_min + 0.5 * (lr - lr_min) * (1 + math.cos(math.pi * min(max(progress, 0.0), 1.0)))


def _dist_info() -> tuple[int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    return (int(os.environ.get("RANK", "0")), world)


def _agree(flag: bool, world: int) -> bool:
    """True on every rank as soon as one rank says so (keeps DDP ranks stepping together)."""
    if world == 1:
        return flag
    t = torch.tensor([float(flag)])
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return bool(t.item())


def _save_state(out: Path, net: TopoRigNet, opt: torch.optim.Optimizer, state: dict, meta: dict) -> None:
    save_weights(out / "last.safetensors", net, meta)
    tensors = {}
    for i, (pid, st) in enumerate(opt.state_dict()["state"].items()):
        for k, v in st.items():
            tensors[f"{pid}.{k}"] = v.detach().cpu().reshape(-1) if v.dim() == 0 else v.detach().cpu()
    with atomic_path(out / "optimizer.safetensors") as tmp:
        save_file(tensors, str(tmp))
    atomic_write_text(out / "state.json", json.dumps(state, indent=2))


def _load_state(out: Path, net: TopoRigNet, opt: torch.optim.Optimizer) -> dict:
    loaded, _ = load_weights(out / "last.safetensors")
    net.load_state_dict(loaded.state_dict())
    tensors = load_file(str(out / "optimizer.safetensors"))
    sd = opt.state_dict()
    for key, v in tensors.items():
        pid, name = key.split(".", 1)
        sd["state"].setdefault(int(pid), {})[name] = v.reshape(()) if name == "step" else v
    opt.load_state_dict(sd)
    return json.loads((out / "state.json").read_text())


def train(cfg: TrainConfig, on_progress=None, on_images=None) -> dict:
    """Train and return the final summary. ``on_progress(done, total, info)`` drives a bar;
    ``on_images(done, total)`` the rendering of stage-2 image pairs."""
    cfg.check()
    rank, world = _dist_info()
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if cfg.device.startswith("cuda") else "gloo")
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed + 1000 * rank)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    data = DataDir(cfg.data)
    manifest = data.manifest
    train_set = load_split(cfg, data, "train")
    val_set = load_split(cfg, data, "val", limit=cfg.val_meshes) if rank == 0 else []
    if not train_set:
        raise DataError(f"{cfg.data}: no training samples for streams {cfg.streams}")

    prior_dim = 3 + len(CONFIDENCE_CHANNELS) if cfg.model == "toporig" else 0
    net_cfg = NetworkConfig(width=cfg.width, global_width=cfg.width, cond_width=cfg.width,
                            dropout=cfg.dropout, prior_dim=prior_dim)
    if cfg.init:
        init_net, _ = load_weights(cfg.init, cfg.device)
        if init_net.cfg.prior_dim != prior_dim:
            raise DataError(f"{cfg.init}: a {'corrective' if init_net.corrective else 'paper'} "
                            f"checkpoint cannot start a --model {cfg.model} run")
        net_cfg = init_net.cfg  # the checkpoint's widths win over --width
        cfg.width, cfg.dropout = net_cfg.width, net_cfg.dropout
    net = TopoRigNet(net_cfg).to(cfg.device)
    if cfg.init:
        net.load_state_dict(init_net.state_dict())
    images = (image_supervision(cfg, data, train_set, on_images if rank == 0 else None, rank,
                                world) if cfg.stage == 2 else {})
    model = torch.nn.parallel.DistributedDataParallel(net) if world > 1 else net
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.learning_rate, weight_decay=0.0)

    queries = [max(1, min(cfg.batch, cfg.vertex_budget // m.num_vertices)) for m in train_set]
    steps_per_epoch = max(1, len(train_set) // world)  # an epoch visits each mesh once
    total = steps_per_epoch * cfg.epochs
    state = {"step": 0, "best_val_mae": None, "epoch": 0, "elapsed_s": 0.0}
    if cfg.resume and (out / "state.json").exists():
        state = _load_state(out, net, opt)
        rng = np.random.default_rng(cfg.seed + 1000 * rank + state["step"])
    meta = {"train_config": {k: str(v) if isinstance(v, Path) else v for k, v in asdict(cfg).items()},
            "controls": manifest["controls"], "data": {"manifest_hash": manifest.get("hashes"),
                                                        "settings": manifest.get("settings")}}
    log = open(out / "log.jsonl", "a", buffering=1) if rank == 0 else None  # line-buffered
    if log and (cfg.init or net.corrective) and state["step"] == 0 and val_set:
        # the starting point is a candidate too (a corrective network's step 0 is the prior
        # itself): training keeps it unless it does better
        metrics = validate(net, val_set, cfg)
        log.write(json.dumps({"step": 0, "epoch": 0.0, "val": metrics}) + "\n")
        state["best_val_mae"] = metrics["all"]["model"]["mae_mm"]
        save_weights(out / "best.safetensors", net, {**meta, "val": metrics, "step": 0,
                                                     "epoch": 0.0, "train_seconds": 0.0})
    start, last_ckpt = time.time() - state["elapsed_s"], time.time()
    net.train()
    while state["step"] < total:
        step = state["step"]
        # With a time budget the schedule follows whichever runs out first, steps or minutes.
        progress_ = step / total
        if cfg.max_minutes:
            progress_ = max(progress_, (time.time() - start) / (60 * cfg.max_minutes))
        for g in opt.param_groups:
            g["lr"] = cosine_lr(progress_, cfg.learning_rate, cfg.lr_min)
        pick = int(rng.integers(len(train_set)))
        mesh = train_set[pick]
        supervised = np.flatnonzero(mesh.supervised)
        rows = rng.choice(supervised, size=min(len(supervised), queries[pick]), replace=False)
        if cfg.stage == 2:
            loss, items = stage2_step_loss(model, mesh, images.get(mesh.name), rng, cfg,
                                           queries[pick])
        else:
            loss, items = mesh_step_loss(model, mesh, rows, rng, cfg)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        gnorm = float(torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.clip))
        opt.step()
        state["step"] = step + 1
        state["elapsed_s"] = time.time() - start
        if log:
            log.write(json.dumps({"step": step + 1, "lr": opt.param_groups[0]["lr"], "grad": gnorm,
                                  "V": mesh.num_vertices, **items}) + "\n")
        if on_progress:
            on_progress(step + 1, total, f"loss {items['total']:.4f} vtx {items['vtx']:.4f}")
        epoch_end = (step + 1) % steps_per_epoch == 0
        timeout = _agree(cfg.max_minutes is not None and state["elapsed_s"] > 60 * cfg.max_minutes,
                         world)
        if rank == 0 and (epoch_end or timeout or state["step"] == total):
            metrics = validate(net, val_set, cfg) if val_set else {}
            state["epoch"] = state["step"] / steps_per_epoch
            mae = metrics.get("all", {}).get("model", {}).get("mae_mm")
            log.write(json.dumps({"step": step + 1, "epoch": state["epoch"], "val": metrics}) + "\n")
            log.flush()
            better = mae is not None and (state["best_val_mae"] is None
                                          or mae < state["best_val_mae"])
            if better and beats_prior(metrics):
                state["best_val_mae"] = mae
                save_weights(out / "best.safetensors", net,
                             {**meta, "val": metrics, "step": step + 1, "epoch": state["epoch"],
                              "train_seconds": state["elapsed_s"]})
        if rank == 0 and (time.time() - last_ckpt > 60 * cfg.checkpoint_minutes or timeout
                          or state["step"] == total):
            _save_state(out, net, opt, state, {**meta, "step": state["step"]})
            last_ckpt = time.time()
        if timeout:
            break
    if log:
        log.close()
    if world > 1:
        dist.barrier()
    return state
