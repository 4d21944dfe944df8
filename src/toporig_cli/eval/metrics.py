"""The paper's §4.1 error protocol on displacement fields.

Each neutral is standardized to a height of 240 mm, where height is the neutral's extent along
its up axis with whatever parts the mesh includes. Only vertices whose reference displacement
exceeds a threshold count (0.01 mm; 1 mm for the moving-region mask). MAE is coordinate-wise;
Q95 is the 95th percentile of per-vertex Euclidean error. Both are averaged over
identity-control pairs by the caller.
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
