"""Run the network on one welded head: the learned displacements of K controls.

Dimension letters: V welded vertices, F faces, K controls, B controls decoded at once.

The AU-independent work (features, vertex and global encoders, first surface term) runs once
(``TopoRigNet.encode``); controls are decoded ``chunk`` at a time (``TopoRigNet.decode``), so
peak memory is the encoder's plus (chunk, V, H) activations, never (K, V, H): a 100k-vertex
head decodes in a few hundred MB whatever K is.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from toporig_cli.controls import ICT_NAMES, NUM_CONTROLS
from toporig_cli.errors import WeightsError
from toporig_cli.features.landmark_features import FOURIER_BANDS
from toporig_cli.model.inputs import MeshInputs, mesh_inputs
from toporig_cli.model.network import TopoRigNet

DEFAULT_CHUNK = 8
"""Controls decoded per network call."""


def chunk_for(num_vertices: int, width: int = 128, budget_bytes: float = 1.5e9) -> int:
    """Controls per decode call so that ~12 live (B, V, width) float32 activations fit
    ``budget_bytes``; between 1 and ``DEFAULT_CHUNK``."""
    per = 12 * 4 * width * max(num_vertices, 1)
    return int(np.clip(budget_bytes // per, 1, DEFAULT_CHUNK))


def resolve_device(device: str | None) -> str:
    """"cpu", "cuda" (or "cuda:N"); None picks cuda when available. Raises WeightsError when
    cuda is asked for and missing."""
    if device is None:
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise WeightsError(f"--device {device}: this torch build has no CUDA device available")
    if device != "cpu" and not device.startswith("cuda"):
        raise WeightsError(f"--device must be cpu or cuda, got {device!r}")
    return device


def predict_displacements(net: TopoRigNet, vertices: np.ndarray, faces: np.ndarray,
                          landmarks: np.ndarray | None, up: np.ndarray, forward: np.ndarray,
                          controls: Sequence[str], *, chunk_vertices: int | None = None,
                          device: str = "cpu", fourier: bool = True,
                          inputs: MeshInputs | None = None) -> np.ndarray:
    """World-space displacements of ``controls`` on a welded head.

    Args:
        net: the network (put in eval mode here; dropout off).
        vertices: (V, 3) float64 welded world positions; faces: (F, 3) int64.
        landmarks: (478, 3) world landmarks (NaN where missing) or None.
        up, forward: (3,) head axes in world coordinates.
        controls: (K,) ICT names to decode.
        chunk_vertices: controls decoded per call (default from V: ``chunk_for``). (The name is
            historical: it bounds the (chunk, V, H) activations.)
        device: torch device of ``net``'s parameters.
        fourier: False zeroes the Fourier channels, for weights trained without them.
        inputs: precomputed ``mesh_inputs`` (skips the feature computation).
    Returns:
        (K, V, 3) float32 world-space deltas.
    """
    unknown = [c for c in controls if c not in ICT_NAMES]
    if unknown:
        raise ValueError(f"unknown controls {unknown}")
    if net.cfg.num_controls != NUM_CONTROLS:
        raise WeightsError(f"weights expect {net.cfg.num_controls} controls, this tool has "
                           f"{NUM_CONTROLS}")
    if inputs is None:
        inputs = mesh_inputs(vertices, faces, landmarks, up, forward)
    k, v = len(controls), len(inputs.normalized)
    out = np.zeros((k, v, 3), np.float32)
    if k == 0:
        return out
    chunk = int(chunk_vertices) if chunk_vertices else chunk_for(v, net.cfg.width)
    z = inputs.z
    if not fourier:
        z = z.clone()
        z[:, -6 * FOURIER_BANDS:] = 0.0
    ids = torch.tensor([ICT_NAMES.index(c) for c in controls], dtype=torch.int64)
    net.eval()
    with torch.no_grad():
        z = z.to(device)
        adj = inputs.adjacency.to(device)
        encoded = net.encode(z, adj)
        eye = torch.eye(NUM_CONTROLS, device=device)
        for start in range(0, k, chunk):
            c_au = eye[ids[start:start + chunk].to(device)]
            d = net.decode(encoded, adj, c_au).float().cpu().numpy()
            out[start:start + len(d)] = inputs.to_world(d.astype(np.float64))
    return out


def fourier_from_meta(meta: dict) -> bool:
    """Whether weights were trained with the Fourier channels (``train_config.fourier``)."""
    cfg = meta.get("train_config") or {}
    return bool(cfg.get("fourier", True))
