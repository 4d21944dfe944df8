"""Image-supervised losses of App. B.2 (stage 2), on projected predictions.

Landmark quantities are in image widths (pixels / image width), so they do not depend on the
render size; flow is in pixels of the 128 x 128 prediction grid (the Charbonnier epsilon of
0.01 is a pixel scale). Every term returns one value per query. Dimension letters: B queries, V vertices,
K eyelid-set landmarks (20 lid points, then 4 corners), P lid pairs, N pixels.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch
import torch.nn.functional as F

from toporig_cli.landmarks.schema import EYE_CORNERS, LID_PAIRS
from toporig_cli.train.losses import geometry_terms

if TYPE_CHECKING:
    from toporig_cli.train.image_targets import EyeTarget, MeshImages

BETA_EYELID = 0.05
BETA_DEPTH = 0.01
FLOW_EPS = 0.01
LAMBDA_FLOW = 0.1
LAMBDA_EYELID_IMAGE = 3.0
LAMBDA_EYELID_BLINK = 5.0
LAMBDA_ANCHOR = 500.0
IMG_DISP, IMG_SMOOTH, IMG_EDGE, IMG_NORMAL = 0.05, 1.5, 0.05, 0.05
BLINK_UPPER, BLINK_LOWER = 0.8, 0.2
FLOW_SIZE = 128

SIDES = ("right", "left")
EYELID_SET = np.array([i for s in SIDES for pair in LID_PAIRS[s] for i in pair]
                      + [i for s in SIDES for i in EYE_CORNERS[s]])
"""MediaPipe ids of the eyelid set: 20 lid points (right eye's 5 pairs, then the left's), then
the 4 corners (right outer, inner, left outer, inner)."""
CORNER_ROWS = np.array([(20 + 2 * j, 21 + 2 * j) for j in range(2) for _ in range(10)])
"""(20, 2) rows of each lid point's eye corners in the eyelid set."""
PAIR_ROWS = np.arange(20).reshape(10, 2)
"""(10, 2) (upper, lower) rows in the eyelid set; pairs 0-4 are the right eye, 5-9 the left."""


def project(cam: torch.Tensor, focal: float, aspect: float = 1.0) -> torch.Tensor:
    """Camera-space points (..., 3) -> image coordinates (..., 2) in image widths."""
    return torch.stack([focal * cam[..., 0] / cam[..., 2] + 0.5,
                        focal * cam[..., 1] / cam[..., 2] + 0.5 * aspect], dim=-1)


def _smooth_l1(x: torch.Tensor, y: torch.Tensor, beta: float,
               weight: torch.Tensor | None = None) -> torch.Tensor:
    """Smooth-L1 averaged over all but the first (query) axis; ``weight`` (B, K) weighs the
    second axis (0 leaves an entry out)."""
    loss = F.smooth_l1_loss(x, y.expand_as(x), beta=beta, reduction="none")
    if weight is None:
        return loss.flatten(1).mean(1)
    per = loss.flatten(2).mean(2) if loss.dim() > 2 else loss
    return (per * weight).sum(1) / weight.sum(1).clamp(min=1e-9)


def eyelid_motion_loss(p0: torch.Tensor, p1: torch.Tensor, corner_rows: torch.Tensor,
                       target: torch.Tensor, eye_width: float,
                       weight: torch.Tensor | None = None) -> torch.Tensor:
    """L_motion (B,): Smooth-L1 (beta 0.05) between the projected motion of the 20 lid points,
    minus the mean motion of their eye's corners, over the neutral eye width, and ``target``.

    p0: (K, 2) neutral and p1: (B, K, 2) deformed projected eyelid set; corner_rows: (20, 2)
    rows of each lid point's two corners; target: (B, 20, 2); weight: optional (B, 20).
    """
    motion = p1 - p0
    corner = 0.5 * (motion[:, corner_rows[:, 0]] + motion[:, corner_rows[:, 1]])
    return _smooth_l1((motion[:, : len(corner_rows)] - corner) / eye_width, target, BETA_EYELID,
                      weight)


def lid_gaps(points: torch.Tensor, pairs: torch.Tensor) -> torch.Tensor:
    """(..., P) distance between paired upper/lower lid points (..., K, 2)."""
    return (points[..., pairs[:, 0], :] - points[..., pairs[:, 1], :]).norm(dim=-1)


def eyelid_gap_loss(p0: torch.Tensor, p1: torch.Tensor, pairs: torch.Tensor,
                    target: torch.Tensor, eye_width: float,
                    weight: torch.Tensor | None = None) -> torch.Tensor:
    """L_gap (B,): Smooth-L1 between (g0 - g1) / w_mesh and the target gap reduction (B, P),
    optionally weighted per pair (B, P)."""
    pred = (lid_gaps(p0, pairs)[None] - lid_gaps(p1, pairs)) / eye_width
    return _smooth_l1(pred, target, BETA_EYELID, weight)


def depth_anchor_loss(dz: torch.Tensor, eye_width: float) -> torch.Tensor:
    """L_depth (B,): Smooth-L1 (beta 0.01) of depth motion (B, R) in image widths, toward 0."""
    return _smooth_l1(dz / eye_width, dz.new_zeros(()), BETA_DEPTH)


def flow_loss(pred: torch.Tensor, target: torch.Tensor, eps: float = FLOW_EPS) -> torch.Tensor:
    """Masked Charbonnier (B,) over the supervised pixels, pred/target (B, N, 2) in pixels:
    mean over pixels and both channels of sqrt(d^2 + eps^2) - eps."""
    if pred.shape[1] == 0:
        return pred.sum((1, 2)) * 0.0
    return ((pred - target).square().add(eps * eps).sqrt() - eps).mean((1, 2))


def anchor_loss(pred: torch.Tensor, outside: torch.Tensor) -> torch.Tensor:
    """L_anchor (B,): mean squared displacement (B, V, 3) over vertices outside (V,) the
    supervised region."""
    if not bool(outside.any()):
        return pred.sum((1, 2)) * 0.0
    return pred[:, outside].square().sum(-1).mean(-1)


def image_geometry_loss(pred: torch.Tensor, neutral: torch.Tensor, edges: torch.Tensor,
                        faces: torch.Tensor) -> torch.Tensor:
    """L_geom^img (B,) = 0.05 L_disp + 1.5 L_smooth + 0.05 L_edge + 0.05 L_normal."""
    g = geometry_terms(pred, neutral, edges, faces)
    disp = pred.square().sum(-1).mean(-1) / 3
    return IMG_DISP * disp + IMG_SMOOTH * g.smooth + IMG_EDGE * g.edge + IMG_NORMAL * g.normal


def synchronize_coincident(pred: torch.Tensor, group: torch.Tensor, groups: int) -> torch.Tensor:
    """Average the displacements (B, V, 3) of vertices sharing a position; group: (V,) ids."""
    if groups == pred.shape[-2]:
        return pred
    summed = pred.new_zeros(pred.shape[0], groups, 3).index_add(1, group, pred)
    count = torch.bincount(group, minlength=groups).to(pred.dtype)
    return (summed / count[None, :, None])[:, group]


def blink_targets(p0: torch.Tensor, pairs: torch.Tensor, eye_width: float | torch.Tensor
                  ) -> tuple[torch.Tensor, torch.Tensor]:
    """The synthetic full closure from the neutral projected eyelid set (K, 2): each upper lid
    point of ``pairs`` (P, 2) moves 0.8 of the way to its lower partner, the lower one 0.2 of
    the way up. Returns (motion (K, 2), gap reduction (P,)), both in eye widths."""
    up, low = p0[pairs[:, 0]], p0[pairs[:, 1]]
    q1 = p0.clone()
    q1[pairs[:, 0]] = up + BLINK_UPPER * (low - up)
    q1[pairs[:, 1]] = low + BLINK_LOWER * (up - low)
    return (q1 - p0) / eye_width, (lid_gaps(p0, pairs) - lid_gaps(q1, pairs)) / eye_width


def _t(values, dtype: torch.dtype = torch.float32, device: torch.device | str = "cpu"
       ) -> torch.Tensor:
    """numpy / list -> tensor (float32 unless told)."""
    return torch.as_tensor(np.asarray(values), dtype=dtype, device=device)


def _at_anchors(d: torch.Tensor, faces: torch.Tensor, face: torch.Tensor,
                bary: torch.Tensor) -> torch.Tensor:
    """Barycentric interpolation of per-vertex values (B, V, 3) at anchors -> (B, N, 3)."""
    return torch.einsum("nk,bnkc->bnc", bary, d[:, faces[face]])


def image_objective(pred: torch.Tensor, images: "MeshImages", targets: list["EyeTarget"],
                    neutral: torch.Tensor, edges: torch.Tensor, faces: torch.Tensor
                    ) -> tuple[torch.Tensor, dict[str, float]]:
    """L_image (mean over queries) for predictions (B, V, 3) of ``targets``' controls:
    0.1 L_flow + lambda_eyelid (L_motion + 2 L_gap + 2 L_depth) + L_geom^img + 500 L_anchor,
    after coincident vertices are synchronized."""
    dev = pred.device
    pred = synchronize_coincident(pred, _t(images.group, torch.int64, device=dev), images.groups)
    d_cam = pred @ _t(images.to_camera, device=dev)
    eyelid0 = _t(images.eyelid_cam, device=dev)
    eyelid1 = eyelid0 + _at_anchors(d_cam, faces,
                                    _t(images.eyelid_face, torch.int64, device=dev),
                                    _t(images.eyelid_bary, device=dev))
    p0 = project(eyelid0, images.focal, images.aspect)
    p1 = project(eyelid1, images.focal, images.aspect)
    w = images.eye_width
    pair_w = _t([x.pair_weight for x in targets], device=dev)
    motion = eyelid_motion_loss(p0, p1, _t(CORNER_ROWS, torch.int64, device=dev),
                                _t([x.motion for x in targets], device=dev), w,
                                pair_w.repeat_interleave(2, dim=1))
    gap = eyelid_gap_loss(p0, p1, _t(PAIR_ROWS, torch.int64, device=dev),
                          _t([x.gap for x in targets], device=dev), w, pair_w)
    depth, flow, anchor = [], [], []
    depth_scale = images.focal / _t(images.vertex_depth, device=dev)
    pix_face = _t(images.pixel_face, torch.int64, device=dev)
    pix_bary = _t(images.pixel_bary, device=dev)
    for b, x in enumerate(targets):
        region = _t(x.depth, torch.bool, device=dev)
        depth.append(depth_anchor_loss(d_cam[b:b + 1, region, 2] * depth_scale[region], w))
        px = _t(x.pixels, torch.int64, device=dev)
        c0 = _t(images.pixel_cam, device=dev)[px]
        moved = c0 + _at_anchors(d_cam[b:b + 1], faces, pix_face[px], pix_bary[px])
        pred_flow = FLOW_SIZE * (project(moved, images.focal, images.aspect)
                                 - project(c0, images.focal, images.aspect))
        flow.append(flow_loss(pred_flow, _t(x.flow, device=dev)[None]))
        anchor.append(anchor_loss(pred[b:b + 1], _t(x.outside, torch.bool, device=dev)))
    depth_t, flow_t, anchor_t = torch.cat(depth), torch.cat(flow), torch.cat(anchor)
    lam = _t([x.weight for x in targets], device=dev)
    eyelid = lam * (motion + 2 * gap + 2 * depth_t)
    geom = image_geometry_loss(pred, neutral, edges, faces)
    total = LAMBDA_FLOW * flow_t + eyelid + geom + LAMBDA_ANCHOR * anchor_t
    items = {"img": float(total.mean().detach()), "eyelid": float(eyelid.mean().detach()),
             "flow": float(flow_t.mean().detach()), "anchor": float(anchor_t.mean().detach())}
    return total.mean(), items
