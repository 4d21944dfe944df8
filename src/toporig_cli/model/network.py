"""The TopoRig conditional deformation network (paper §3.3, App. B).

Dimension letters: V vertices, B AU queries of one mesh, C = 58 input channels, H hidden width.
All B queries share the AU-independent work: the vertex encoder, the global encoder, the
adjacency and the first conditional layer's surface term.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

import torch
from torch import nn

from toporig_cli.controls import NUM_CONTROLS
from toporig_cli.features.landmark_features import FEATURE_DIM

PRIOR_DELTA_SCALE = 10.0
"""Prior deltas enter the network multiplied by this (normalized-mesh deltas are ~0.01-0.1)."""


@dataclass(frozen=True)
class NetworkConfig:
    """Widths are configurable; depths, dropout and feature size follow the paper."""

    in_dim: int = FEATURE_DIM
    num_controls: int = NUM_CONTROLS
    width: int = 128
    global_width: int = 128
    cond_width: int = 128
    global_layers: int = 2
    cond_layers: int = 2
    dropout: float = 0.3
    prior_dim: int = 0
    """Per-(control, vertex) prior channels (``model.inputs.prior_channels``); 0 is the paper's
    network, which predicts the displacement outright."""

    def to_dict(self) -> dict:
        return asdict(self)


def control_vectors(controls: np.ndarray | torch.Tensor, device: str | torch.device = "cpu"
                    ) -> torch.Tensor:
    """c_AU: (B,) ICT control indices -> (B, 53) one-hot control vectors."""
    ids = torch.as_tensor(controls, dtype=torch.int64, device=device)
    return torch.eye(NUM_CONTROLS, device=device)[ids]


def mlp(in_dim: int, out_dim: int, hidden: int, dropout: float) -> nn.Sequential:
    """Linear -> LayerNorm -> SiLU -> Dropout -> Linear."""
    return nn.Sequential(nn.Linear(in_dim, hidden), nn.LayerNorm(hidden), nn.SiLU(),
                         nn.Dropout(dropout), nn.Linear(hidden, out_dim))


def neighbour_mean(adjacency: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """One-ring mean with self-loops. adjacency: sparse (V, V) row-normalized; x: (..., V, H)."""
    if x.dim() == 2:
        return torch.sparse.mm(adjacency, x)
    b, v, h = x.shape
    flat = x.permute(1, 0, 2).reshape(v, b * h)
    return torch.sparse.mm(adjacency, flat).reshape(v, b, h).permute(1, 0, 2)


def aggregate_input(x: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
    """[h, m, m - h] along the channel axis."""
    return torch.cat([x, m, m - x], dim=-1)


class GlobalEncoder(nn.Module):
    """E_g,in -> L_g mean-aggregation layers (residual + LayerNorm) -> E_g,out -> mean pool."""

    def __init__(self, cfg: NetworkConfig) -> None:
        super().__init__()
        h = cfg.global_width
        self.inp = mlp(cfg.in_dim, h, h, cfg.dropout)
        self.layers = nn.ModuleList(mlp(3 * h, h, h, cfg.dropout) for _ in range(cfg.global_layers))
        self.norms = nn.ModuleList(nn.LayerNorm(h) for _ in range(cfg.global_layers))
        self.out = mlp(h, h, h, cfg.dropout)

    def forward(self, z: torch.Tensor, adjacency: torch.Tensor) -> torch.Tensor:
        """z: (V, C) -> g: (H_g,)."""
        h = self.inp(z)
        for layer, norm in zip(self.layers, self.norms):
            h = norm(h + layer(aggregate_input(h, neighbour_mean(adjacency, h))))
        return self.out(h).mean(dim=0)


class ConditionalLayer(nn.Module):
    """s = E_surf([x, m, m - x]); x' = LayerNorm(x + E_cond([s, c]))."""

    def __init__(self, cfg: NetworkConfig) -> None:
        super().__init__()
        h = cfg.width
        self.surf = mlp(3 * h, h, h, cfg.dropout)
        self.cond = mlp(h + cfg.cond_width, h, h, cfg.dropout)
        self.norm = nn.LayerNorm(h)

    def surface(self, x: torch.Tensor, adjacency: torch.Tensor) -> torch.Tensor:
        return self.surf(aggregate_input(x, neighbour_mean(adjacency, x)))

    def forward(self, x: torch.Tensor, s: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        """x, s: (B, V, H) or (V, H) broadcast; c: (B, H_c) -> (B, V, H)."""
        b, v = c.shape[0], s.shape[-2]
        s = s.expand(b, v, s.shape[-1])
        cc = c[:, None, :].expand(b, v, c.shape[-1])
        return self.norm(x + self.cond(torch.cat([s, cc], dim=-1)))


class TopoRigNet(nn.Module):
    """f(V, N, L, T, c_AU) = displacement per vertex, in normalized mesh units.

    With ``cfg.prior_dim`` > 0 it is the corrective form: the queried control's prior delta
    and the prior's confidence features, encoded per vertex, join the vertex code entering the
    conditional layers, and the output is prior + residual. The residual head starts at zero, so
    an untrained network returns the prior exactly.
    """

    def __init__(self, cfg: NetworkConfig = NetworkConfig()) -> None:
        super().__init__()
        self.cfg = cfg
        self.vertex_encoder = mlp(cfg.in_dim, cfg.width, cfg.width, cfg.dropout)
        self.global_encoder = GlobalEncoder(cfg)
        self.control = mlp(cfg.num_controls + cfg.global_width, cfg.cond_width, cfg.cond_width,
                           cfg.dropout)
        self.layers = nn.ModuleList(ConditionalLayer(cfg) for _ in range(cfg.cond_layers))
        self.displacement = mlp(cfg.width + cfg.cond_width, 3, cfg.width, cfg.dropout)
        nn.init.zeros_(self.displacement[-1].weight)
        nn.init.zeros_(self.displacement[-1].bias)
        if cfg.prior_dim:
            self.prior_encoder = mlp(cfg.prior_dim, cfg.width, cfg.width, cfg.dropout)

    @property
    def corrective(self) -> bool:
        """Whether this is the prior + residual form."""
        return self.cfg.prior_dim > 0

    def residual_is_zero(self) -> bool:
        """True when the residual head outputs exactly zero (an untrained corrective network)."""
        last = self.displacement[-1]
        return bool((last.weight == 0).all() and (last.bias == 0).all())

    def encode(self, z: torch.Tensor, adjacency: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """The AU-independent part: x0 (V, H), first surface term s0 (V, H), g (H_g,)."""
        x0 = self.vertex_encoder(z)
        s0 = self.layers[0].surface(x0, adjacency)
        return x0, s0, self.global_encoder(z, adjacency)

    def decode(self, encoded: tuple[torch.Tensor, ...], adjacency: torch.Tensor,
               c_au: torch.Tensor, prior: torch.Tensor | None = None) -> torch.Tensor:
        """c_au: (B, num_controls) control vectors -> (B, V, 3) displacements.

        prior: (B, V, prior_dim) prior channels, required by the corrective form; its first
        three channels are the prior delta (times ``PRIOR_DELTA_SCALE``) the residual adds to.
        """
        x0, s0, g = encoded
        c = self.control(torch.cat([c_au, g[None].expand(len(c_au), -1)], dim=-1))
        x_in = x0[None]
        if self.corrective:
            if prior is None:
                raise ValueError("the corrective network needs the prior channels")
            x_in = x_in + self.prior_encoder(prior)
        x = self.layers[0](x_in, s0, c)
        for layer in self.layers[1:]:
            x = layer(x, layer.surface(x, adjacency), c)
        cc = c[:, None, :].expand(-1, x.shape[1], -1)
        out = self.displacement(torch.cat([x, cc], dim=-1))
        if self.corrective:
            out = out + prior[..., :3] / PRIOR_DELTA_SCALE
        return out

    def forward(self, z: torch.Tensor, adjacency: torch.Tensor, c_au: torch.Tensor,
                prior: torch.Tensor | None = None) -> torch.Tensor:
        return self.decode(self.encode(z, adjacency), adjacency, c_au, prior)
