"""Mesh-supervised losses of App. B.1, in normalized mesh coordinates.

Dimension letters: B AU queries of one mesh, V vertices, E edges, F faces, K landmark vertices.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

TAU = 1e-3
LAMBDA_LMK = 5.0
ACTIVE_RATIO = 5.0
ACTIVE_MAX = 20.0
LAMBDA_SMOOTH = 0.05
LAMBDA_EDGE = 0.001
LAMBDA_NORMAL = 0.0005
LAMBDA_MAG = 5.0
MAG_LIMIT = 0.12


def set_error(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """E(S) = sum_{i in S} |pred_i - target_i|_1 / (3 |S|), per query. pred/target (B, V, 3),
    mask (B, V) bool -> (B,); NaN where S is empty."""
    err = (pred - target).abs().sum(-1)
    count = mask.sum(-1)
    return torch.where(count > 0, (err * mask).sum(-1) / (3 * count.clamp(min=1)),
                       torch.full_like(count, float("nan"), dtype=pred.dtype))


def vertex_loss(pred: torch.Tensor, target: torch.Tensor, tau: float = TAU) -> torch.Tensor:
    """L_vtx per query (B,): active/inactive balanced, normalized by the mean active magnitude;
    an empty set is left out of the average."""
    mag = target.norm(dim=-1)
    active = mag >= tau
    both = torch.stack([set_error(pred, target, active), set_error(pred, target, ~active)])
    balanced = torch.nanmean(both, dim=0)
    mean_active = (mag * active).sum(-1) / active.sum(-1).clamp(min=1)  # 0 when none is active
    return balanced / mean_active.clamp(min=1e-3)


def edge_lengths(x: torch.Tensor, edges: torch.Tensor) -> torch.Tensor:
    return (x[..., edges[:, 0], :] - x[..., edges[:, 1], :]).norm(dim=-1)


def unit_face_normals(x: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    a, b, c = x[..., faces[:, 0], :], x[..., faces[:, 1], :], x[..., faces[:, 2], :]
    n = torch.cross(b - a, c - a, dim=-1)
    return n / n.norm(dim=-1, keepdim=True).clamp(min=1e-12)


@dataclass
class GeometryTerms:
    smooth: torch.Tensor
    edge: torch.Tensor
    normal: torch.Tensor
    mag: torch.Tensor


def geometry_terms(pred: torch.Tensor, neutral: torch.Tensor, edges: torch.Tensor,
                   faces: torch.Tensor, mag_limit: float = MAG_LIMIT) -> GeometryTerms:
    """The four regularizers of L_geom, each (B,). pred (B, V, 3); neutral (V, 3)."""
    d = pred[..., edges[:, 0], :] - pred[..., edges[:, 1], :]
    smooth = d.square().sum(-1).mean(-1) / 3
    rest = edge_lengths(neutral, edges)
    deformed = edge_lengths(neutral + pred, edges)
    edge = ((deformed - rest) / rest.clamp(min=1e-4)).square().mean(-1)
    normal = (1 - (unit_face_normals(neutral, faces) * unit_face_normals(neutral + pred, faces))
              .sum(-1)).mean(-1)
    mag = (pred.norm(dim=-1) - mag_limit).clamp(min=0).square().mean(-1)
    return GeometryTerms(smooth, edge, normal, mag)


@dataclass
class MeshLoss:
    total: torch.Tensor
    vtx: torch.Tensor
    lmk: torch.Tensor
    active: torch.Tensor
    geom: torch.Tensor

    def items(self) -> dict[str, float]:
        return {k: float(getattr(self, k).detach()) for k in ("total", "vtx", "lmk", "active", "geom")}


def mesh_loss(pred: torch.Tensor, target: torch.Tensor, neutral: torch.Tensor,
              edges: torch.Tensor, faces: torch.Tensor, landmark_vertices: torch.Tensor,
              eps: float = 1e-8) -> MeshLoss:
    """L_mesh = L_vtx + 5 L_lmk + lambda_active^eff L_active + L_geom, averaged over queries.

    landmark_vertices: (K,) vertex ids of the MediaPipe landmarks (their nearest vertices).
    """
    vtx = vertex_loss(pred, target)
    p_k, t_k = pred[:, landmark_vertices], target[:, landmark_vertices]
    everywhere = torch.ones(p_k.shape[:2], dtype=torch.bool, device=pred.device)
    lmk = torch.nan_to_num(set_error(p_k, t_k, everywhere))
    active = torch.nan_to_num(set_error(p_k, t_k, t_k.norm(dim=-1) >= TAU))
    lam_active = torch.clamp(ACTIVE_RATIO * vtx.detach() / (active.detach() + eps), max=ACTIVE_MAX)
    g = geometry_terms(pred, neutral, edges, faces)
    geom = LAMBDA_SMOOTH * g.smooth + LAMBDA_EDGE * g.edge + LAMBDA_NORMAL * g.normal + LAMBDA_MAG * g.mag
    total = vtx + LAMBDA_LMK * lmk + lam_active * active + geom
    return MeshLoss(total.mean(), vtx.mean(), lmk.mean(), active.mean(), geom.mean())
