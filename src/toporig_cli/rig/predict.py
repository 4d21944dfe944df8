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
from toporig_cli.model.network import TopoRigNet, control_vectors, neighbour_mean

DEFAULT_CHUNK = 8
"""Controls decoded per network call."""
TILE = 16384
"""Vertex rows per step of ``SplitDecoder``: bounds its (B, TILE, H) temporaries (smaller
tiles were measured slower on CPU: per-call overhead beats cache locality)."""


def chunk_for(num_vertices: int, width: int = 128, budget_bytes: float = 1.5e9) -> int:
    """Controls per decode call so that ~12 live (B, V, width) float32 activations fit
    ``budget_bytes``; between 1 and ``DEFAULT_CHUNK``."""
    per = 12 * 4 * width * max(num_vertices, 1)
    return int(np.clip(budget_bytes // per, 1, DEFAULT_CHUNK))


def auto_threads() -> int:
    """Torch CPU threads for one rig: the cores the other processes leave free (cpu count minus
    the 1-minute load average, at least 1, at most torch's default). On a busy machine one
    thread is much faster than two that wait on each other at every barrier (measured on the
    2-core dev box at load ~5: the 100k-face network stage 18.5 s with 1 thread, 31.6 s with
    2). ``OMP_NUM_THREADS`` set by the user wins."""
    import os

    if os.environ.get("OMP_NUM_THREADS"):
        return torch.get_num_threads()
    try:
        load = os.getloadavg()[0]
    except OSError:
        return torch.get_num_threads()
    free = (os.cpu_count() or 1) - load
    return int(np.clip(round(free), 1, torch.get_num_threads()))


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
                          inputs: MeshInputs | None = None, fast: bool = True) -> np.ndarray:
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
        fast: use ``SplitDecoder`` (the same function, fewer multiplications) instead of
            ``TopoRigNet.decode``.
    Returns:
        (K, V, 3) float32 world-space deltas.
    """
    unknown = [c for c in controls if c not in ICT_NAMES]
    if unknown:
        raise ValueError(f"unknown controls {unknown}")
    if net.cfg.num_controls != NUM_CONTROLS:
        raise WeightsError(f"weights expect {net.cfg.num_controls} controls, this tool has "
                           f"{NUM_CONTROLS}")
    if net.corrective:
        raise WeightsError("these weights correct a prior (``correct_prior``), they are not the "
                           "paper's network")
    if inputs is None:
        inputs = mesh_inputs(vertices, faces, landmarks, up, forward)
    k, v = len(controls), len(inputs.normalized)
    out = np.zeros((k, v, 3), np.float32)
    if k == 0:
        return out
    chunk = int(chunk_vertices) if chunk_vertices else chunk_for(v, net.cfg.width)
    z, ids = _query(inputs, controls, fourier)
    net.eval()
    with torch.no_grad():
        z = z.to(device)
        adj = inputs.adjacency.to(device)
        encoded = net.encode(z, adj)
        split = SplitDecoder(net, encoded) if fast and _splittable(net) else None
        for start in range(0, k, chunk):
            c_au = control_vectors(ids[start:start + chunk], device)
            d = (split(adj, c_au) if split is not None else net.decode(encoded, adj, c_au))
            d = d.float().cpu().numpy()
            out[start:start + len(d)] = inputs.to_world(d.astype(np.float64))
    return out


def _query(inputs: MeshInputs, controls: Sequence[str], fourier: bool
           ) -> tuple[torch.Tensor, torch.Tensor]:
    """The features (Fourier channels zeroed for weights trained without them) and the
    controls' ICT indices."""
    z = inputs.z
    if not fourier:
        z = z.clone()
        z[:, -6 * FOURIER_BANDS:] = 0.0
    return z, torch.tensor([ICT_NAMES.index(c) for c in controls], dtype=torch.int64)


def correct_prior(net: TopoRigNet, inputs: MeshInputs, prior_deltas: np.ndarray,
                  confidence: np.ndarray, controls: Sequence[str], *, device: str = "cpu",
                  chunk: int | None = None, fourier: bool = True) -> np.ndarray:
    """prior + the corrective network's residual, world space (K, V, 3) float32.

    ``prior_deltas`` (K, V, 3) world deltas of ``controls`` and ``confidence`` (V, C) come from
    ``prior.expressions.transfer_expressions``. An untrained residual (a zero head) returns
    the prior itself without running the network.
    """
    from toporig_cli.model.inputs import prior_channels

    if not net.corrective:
        raise WeightsError("these weights are the paper's network, not a corrective one")
    prior_deltas = np.asarray(prior_deltas, np.float32)
    if net.residual_is_zero() or len(controls) == 0:
        return prior_deltas.copy()
    k, v = prior_deltas.shape[:2]
    chunk = int(chunk) if chunk else chunk_for(v, net.cfg.width)
    z, ids = _query(inputs, controls, fourier)
    out = np.empty_like(prior_deltas)
    net.eval()
    with torch.no_grad():
        adj = inputs.adjacency.to(device)
        encoded = net.encode(z.to(device), adj)
        for start in range(0, k, chunk):
            sl = slice(start, start + chunk)
            p = prior_channels(inputs, prior_deltas[sl], confidence).to(device)
            d = net.decode(encoded, adj, control_vectors(ids[sl], device), p)
            out[sl] = inputs.to_world(d.float().cpu().numpy().astype(np.float64))
    return out


def fourier_from_meta(meta: dict) -> bool:
    """Whether weights were trained with the Fourier channels (``train_config.fourier``)."""
    cfg = meta.get("train_config") or {}
    return bool(cfg.get("fourier", True))


class SplitDecoder:
    """``TopoRigNet.decode`` in eval mode, computed with fewer multiplications (same result up
    to float rounding; tests/test_rig.py compares them).

    Every first Linear whose input is a concatenation is split into its column blocks:
    - ``E_cond([s, c])`` = ``s Ws^T + (c Wc^T + b)``: the AU part is one (B, H) row per AU, and
      in the first conditional layer ``s0 Ws^T`` is shared by all AUs, computed once;
    - ``E_surf([x, m, m - x])`` = ``x (W1 - W3)^T + m (W2 + W3)^T + b`` (two H x H products
      instead of one 3H x H);
    - the displacement head ``[x, c]`` likewise.
    On a 100k-face head this is ~1.8x fewer multiply-adds per AU than ``decode``.
    """

    def __init__(self, net: TopoRigNet, encoded: tuple[torch.Tensor, ...]) -> None:
        self.net = net
        self.x0, s0, self.g = encoded
        h = net.cfg.width
        self.cond = []
        for i, layer in enumerate(net.layers):
            lin = layer.cond[0]
            ws, wc = lin.weight[:, :h], lin.weight[:, h:]
            self.cond.append((ws, wc, lin.bias))
        self.s0 = s0 @ self.cond[0][0].T  # (V, hidden), shared by every AU
        self.surf = []
        for layer in net.layers:
            lin = layer.surf[0]
            w1, w2, w3 = lin.weight[:, :h], lin.weight[:, h:2 * h], lin.weight[:, 2 * h:]
            self.surf.append(((w1 - w3).T.contiguous(), (w2 + w3).T.contiguous(), lin.bias))
        lin = net.displacement[0]
        self.disp = (lin.weight[:, :h].T.contiguous(), lin.weight[:, h:], lin.bias)

    @staticmethod
    def _tail(mlp: torch.nn.Sequential, pre: torch.Tensor) -> torch.Tensor:
        """The rest of ``mlp`` after its first Linear: LayerNorm -> SiLU -> (Dropout) -> Linear."""
        ln = mlp[1]
        h = torch.nn.functional.layer_norm(pre, ln.normalized_shape, ln.weight, ln.bias, ln.eps)
        return mlp[4](torch.nn.functional.silu(h, inplace=True))

    def _first(self, i: int, x: torch.Tensor | None, m: torch.Tensor | None, rows: slice,
               cterm: torch.Tensor) -> torch.Tensor:
        """Conditional layer i on the vertex rows ``rows``: (B, T, H)."""
        layer = self.net.layers[i]
        ws = self.cond[i][0]
        if i == 0:
            pre = self.s0[rows][None] + cterm
            base = self.x0[rows][None]
        else:
            wa, wm, bs = self.surf[i]
            xt = x[:, rows]
            s = self._tail(layer.surf, torch.baddbmm(bs, xt, wa.expand(len(xt), -1, -1))
                           .add_(m[:, rows] @ wm))
            pre = (s @ ws.T).add_(cterm)
            base = xt
        out = self._tail(layer.cond, pre).add_(base)
        return torch.nn.functional.layer_norm(out, layer.norm.normalized_shape,
                                              layer.norm.weight, layer.norm.bias,
                                              layer.norm.eps)

    def __call__(self, adjacency: torch.Tensor, c_au: torch.Tensor) -> torch.Tensor:
        """c_au: (B, num_controls) -> (B, V, 3), as ``TopoRigNet.decode``.

        Every step but the one-ring mean is per vertex, so it runs in vertex tiles of
        ``TILE`` rows, which bounds the temporaries."""
        net = self.net
        c = net.control(torch.cat([c_au, self.g[None].expand(len(c_au), -1)], dim=-1))
        b, v = len(c_au), len(self.x0)
        cterms = [(c @ wc.T + bias)[:, None, :] for _, wc, bias in self.cond]
        wx, wcd, bd = self.disp
        dterm = (c @ wcd.T + bd)[:, None, :]
        tiles = [slice(i, min(i + TILE, v)) for i in range(0, v, TILE)]
        x = torch.empty((b, v, net.cfg.width), dtype=self.x0.dtype, device=self.x0.device)
        for rows in tiles:
            x[:, rows] = self._first(0, None, None, rows, cterms[0])
        n = len(net.layers)
        for i in range(1, n):
            m = neighbour_mean(adjacency, x)
            x_new = torch.empty_like(x)
            for rows in tiles:
                x_new[:, rows] = self._first(i, x, m, rows, cterms[i])
            x = x_new
            del m
        out = torch.empty((b, v, 3), dtype=x.dtype, device=x.device)
        for rows in tiles:
            out[:, rows] = self._tail(net.displacement, (x[:, rows] @ wx).add_(dterm))
        return out

def _splittable(net: TopoRigNet) -> bool:
    """The split form assumes the paper's block layout (mlp = Linear, LayerNorm, SiLU, Dropout,
    Linear); anything else falls back to ``decode``."""
    from torch import nn

    def ok(m: nn.Module) -> bool:
        return (isinstance(m, nn.Sequential) and len(m) == 5 and isinstance(m[0], nn.Linear)
                and isinstance(m[1], nn.LayerNorm) and isinstance(m[2], nn.SiLU)
                and isinstance(m[4], nn.Linear))

    return all(ok(l.cond) and ok(l.surf) for l in net.layers) and ok(net.displacement) \
        and not net.training and not net.corrective
