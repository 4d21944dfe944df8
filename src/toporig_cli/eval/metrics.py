"""The paper's §4.1 error protocol on displacement fields.

Each neutral is standardized to a height of 240 mm, where height is the neutral's extent along
its up axis with whatever parts the mesh includes. Only vertices whose reference displacement
exceeds a threshold count (0.01 mm; 1 mm for the moving-region mask). MAE is coordinate-wise;
Q95 is the 95th percentile of per-vertex Euclidean error. Both are averaged over
identity-control pairs by the caller (``summarize``); a method's numbers are also given as a
fraction of the zero-displacement method's on the same pairs (``fraction_of``).

``best_gain`` and ``pair_error(..., gain=...)`` serve reference rigs: the error after the best
per-control gain tells a rig whose shapes are right but whose amplitude differs from a wrong one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

HEAD_HEIGHT_MM = 240.0
MASK_MM = 0.01
MOVING_MASK_MM = 1.0


def mm_scale(head_height: float) -> float:
    """Factor from the mesh's units to millimetres at a 240 mm head height."""
    return HEAD_HEIGHT_MM / float(head_height)


@dataclass(frozen=True)
class PairError:
    """Errors of one identity-control pair, in mm; NaN when the mask is empty."""

    mae: float
    q95: float
    count: int


def reference_mask(ref: np.ndarray, scale_mm: float, mask_mm: float = MASK_MM) -> np.ndarray:
    """(V,) bool: vertices whose reference displacement (V, 3) exceeds ``mask_mm`` (in mm)."""
    return np.linalg.norm(np.asarray(ref, np.float64), axis=1) * scale_mm > mask_mm


def pair_error(pred: np.ndarray, ref: np.ndarray, scale_mm: float,
               mask_mm: float = MASK_MM) -> PairError:
    """pred, ref: (V, 3) displacements in mesh units; ``scale_mm`` from ``mm_scale``."""
    ref_mm = np.asarray(ref, np.float64) * scale_mm
    err = (np.asarray(pred, np.float64) * scale_mm - ref_mm)
    mask = np.linalg.norm(ref_mm, axis=1) > mask_mm
    if not mask.any():
        return PairError(float("nan"), float("nan"), 0)
    e = err[mask]
    return PairError(float(np.abs(e).mean()), float(np.quantile(np.linalg.norm(e, axis=1), 0.95)),
                     int(mask.sum()))


def summarize(errors: list[PairError]) -> dict[str, float]:
    """Equal-weight average over pairs with a non-empty mask."""
    ok = [e for e in errors if e.count > 0]
    if not ok:
        return {"mae_mm": float("nan"), "q95_mm": float("nan"), "pairs": 0}
    return {"mae_mm": float(np.mean([e.mae for e in ok])),
            "q95_mm": float(np.mean([e.q95 for e in ok])), "pairs": len(ok)}


def pair_errors(pred: np.ndarray, ref: np.ndarray, scale_mm: float,
                masks_mm: tuple[float, ...] = (MASK_MM, MOVING_MASK_MM)) -> tuple[PairError, ...]:
    """``pair_error`` of (V, 3) ``pred`` against (V, 3) ``ref`` for each mask threshold."""
    return tuple(pair_error(pred, ref, scale_mm, m) for m in masks_mm)


def vertex_error_mm(pred: np.ndarray, ref: np.ndarray, scale_mm: float) -> np.ndarray:
    """(V,) per-vertex Euclidean error in mm of (V, 3) displacements (for error maps)."""
    return np.linalg.norm(np.asarray(pred, np.float64) - np.asarray(ref, np.float64),
                          axis=1) * scale_mm


def best_gain(pred: np.ndarray, ref: np.ndarray, scale_mm: float = 1.0,
              mask_mm: float = MASK_MM) -> float:
    """The scalar g minimizing |g * pred - ref|^2 over the masked vertices of (V, 3) fields
    (0 when ``pred`` is zero there)."""
    mask = reference_mask(ref, scale_mm, mask_mm)
    p = np.asarray(pred, np.float64)[mask]
    r = np.asarray(ref, np.float64)[mask]
    den = float((p * p).sum())
    return float((p * r).sum() / den) if den > 0 else 0.0


def fraction_of(method: dict[str, float], zero: dict[str, float]) -> dict[str, float]:
    """A method's summary (``summarize``) as fractions of zero displacement's on the same pairs:
    {"mae_frac", "q95_frac"} (NaN when zero's is 0 or NaN)."""
    def frac(a: float, b: float) -> float:
        return float(a / b) if b and np.isfinite(b) and np.isfinite(a) else float("nan")
    return {"mae_frac": frac(method["mae_mm"], zero["mae_mm"]),
            "q95_frac": frac(method["q95_mm"], zero["q95_mm"])}


FOLD_FACE_SHARE = 0.005
"""A target is folded/torn when more than this share of its moving faces flips..."""
TEAR_STRETCH = 3.0
"""...or any edge of a moving face stretches past this factor."""


def folded_or_torn(vertices: np.ndarray, faces: np.ndarray, delta: np.ndarray,
                   scale_mm: float, mask_mm: float = MASK_MM) -> bool:
    """Whether one target (V, 3) folds or tears the neutral (V, 3) / (F, 3): more than
    ``FOLD_FACE_SHARE`` of the moving faces (any corner moves > ``mask_mm``) turn their normal
    past 90 deg, or an edge of a moving face grows past ``TEAR_STRETCH`` x its neutral length."""
    moving = (np.linalg.norm(delta, axis=1) * scale_mm > mask_mm)[faces].any(1)
    if not moving.any():
        return False
    f = faces[moving]
    v0 = np.asarray(vertices, np.float64)
    v1 = v0 + delta

    def normals(v: np.ndarray) -> np.ndarray:
        return np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])

    flipped = np.einsum("fc,fc->f", normals(v0), normals(v1)) < 0
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    l0 = np.linalg.norm(v0[e[:, 0]] - v0[e[:, 1]], axis=1)
    l1 = np.linalg.norm(v1[e[:, 0]] - v1[e[:, 1]], axis=1)
    stretched = (l1 > TEAR_STRETCH * np.maximum(l0, 1e-12)) & (l0 > 0)
    return bool(flipped.mean() > FOLD_FACE_SHARE or stretched.any())
