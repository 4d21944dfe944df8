"""Stage 2 (App. B.2): starts from stage 1 at lr 1e-4 and adds, with equal outer weights, the
image objective on the 8 eye-region controls and mesh-only refinement streams for AU24, 25,
26, 27, 28, 33, 34 and 40, next to the stage-1 mesh objective from both streams.

Each optimizer step takes one mesh and runs its three kinds of query in one forward pass:
mesh rows (any supervised control), refinement rows and image rows.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist

from toporig_cli.controls import LEARNED, REFINEMENT
from toporig_cli.data.dataset import DataDir
from toporig_cli.data.image_pairs import coarsened_source, pair_folders, write_rendered_pairs
from toporig_cli.features.landmark_features import drop_landmarks
from toporig_cli.model.network import control_vectors
from toporig_cli.train.config import TrainConfig
from toporig_cli.train.image_losses import image_objective
from toporig_cli.train.image_targets import MeshImages, mesh_images
from toporig_cli.train.losses import mesh_loss
from toporig_cli.train.samples import TrainingMesh

log = logging.getLogger(__name__)

REFINE_ROWS = 4
IMAGE_ROWS = 4
REFINEMENT_ROWS = np.array([LEARNED.index(n) for n in REFINEMENT])


def image_supervision(cfg: TrainConfig, data: DataDir, train_set: list[TrainingMesh],
                      on_progress=None, rank: int = 0, world: int = 1) -> dict[str, MeshImages]:
    """Sample id -> image supervision, from ``cfg.image_pairs`` or, when that is not given,
    pairs rendered into ``RUN/image_pairs`` for up to ``cfg.image_meshes`` training meshes."""
    root = Path(cfg.image_pairs) if cfg.image_pairs else Path(cfg.out) / "image_pairs"
    if not cfg.image_pairs:
        ids = {m.name for m in train_set}
        records = [r for r in data.records if r["id"] in ids]
        if cfg.image_meshes and len(records) > cfg.image_meshes:
            records = [records[i] for i in
                       np.linspace(0, len(records) - 1, cfg.image_meshes).astype(int)]
        if rank == 0:  # one renderer; the other ranks wait and read
            write_rendered_pairs(data, root, records, reference=coarsened_source(data),
                                 on_progress=on_progress)
        if world > 1:
            dist.barrier()
    folders = pair_folders(root)
    out: dict[str, MeshImages] = {}
    by_name = {m.name: m for m in train_set}
    for sid, folder in folders.items():
        mesh = by_name.get(sid)
        if mesh is None:
            continue
        images = mesh_images(mesh, data.load(sid), folder)
        if images is not None and images.targets:
            out[sid] = images
    log.info("image supervision on %d of %d training meshes (%s)", len(out), len(train_set), root)
    return out


def stage2_step_loss(net: torch.nn.Module, mesh: TrainingMesh, images: MeshImages | None,
                     rng: np.random.Generator, cfg: TrainConfig, queries: int
                     ) -> tuple[torch.Tensor, dict]:
    """L_mesh (random rows) + L_mesh (refinement rows) + L_image (eye rows) of one mesh."""
    supervised = np.flatnonzero(mesh.supervised)
    extra = max(1, queries // 4)  # refinement and image rows each; big meshes get fewer rows
    refine = np.intersect1d(REFINEMENT_ROWS, supervised)
    refine = rng.choice(refine, size=min(REFINE_ROWS, extra, len(refine)), replace=False)
    picked = []
    if images is not None:
        n = min(IMAGE_ROWS, extra, len(images.targets))
        picked = [images.targets[i] for i in rng.choice(len(images.targets), size=n,
                                                        replace=False)]
    main = rng.choice(supervised, size=max(1, min(len(supervised),
                                                 queries - len(refine) - len(picked))),
                      replace=False)
    controls_rows = np.concatenate([main, refine, [x.row for x in picked]]).astype(np.int64)
    lmk = mesh.inputs.landmarks
    lmk = drop_landmarks(lmk, rng) if lmk is not None else None
    z = mesh.features(lmk, cfg.fourier).to(cfg.device)
    pred = net(z, mesh.inputs.adjacency.to(cfg.device),
               control_vectors(mesh.controls[controls_rows], cfg.device),
               mesh.prior_input(controls_rows, cfg.device))
    neutral = torch.from_numpy(mesh.inputs.normalized.astype(np.float32)).to(cfg.device)
    edges = torch.from_numpy(mesh.inputs.edges).to(cfg.device)
    faces = torch.from_numpy(mesh.faces).to(cfg.device)
    lv = torch.from_numpy(mesh.landmark_vertices).to(cfg.device)
    target = torch.from_numpy(mesh.targets[controls_rows[: len(main) + len(refine)]]
                              .astype(np.float32)).to(cfg.device)
    a, b = len(main), len(main) + len(refine)
    main_loss = mesh_loss(pred[:a], target[:a], neutral, edges, faces, lv)
    total, items = main_loss.total, main_loss.items()
    if len(refine):
        refine_loss = mesh_loss(pred[a:b], target[a:b], neutral, edges, faces, lv)
        total = total + refine_loss.total
        items["refine"] = float(refine_loss.total.detach())
    if picked:
        img, img_items = image_objective(pred[b:], images, picked, neutral, edges, faces)
        total = total + img
        items.update(img_items)
    items["total"] = float(total.detach())
    items["B"] = len(controls_rows)
    return total, items
