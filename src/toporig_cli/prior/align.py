"""Robust similarity alignment of landmark sets (Umeyama with percentile trimming): the first
step of every correspondence (``prior.transfer``, ``prior.expressions``).

Dimension letters: L landmarks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toporig_cli.errors import LandmarkError


@dataclass(frozen=True)
class Similarity:
    """x -> scale * x @ rotation.T + translation.  rotation (3, 3), translation (3,)."""

    scale: float
    rotation: np.ndarray
    translation: np.ndarray

    def apply(self, x: np.ndarray) -> np.ndarray:
        """Points (..., 3) -> (..., 3)."""
        return self.scale * x @ self.rotation.T + self.translation

    def apply_vectors(self, d: np.ndarray) -> np.ndarray:
        """Displacements (..., 3) -> (..., 3) (no translation)."""
        return self.scale * d @ self.rotation.T

    def inverse(self) -> "Similarity":
        return Similarity(1.0 / self.scale, self.rotation.T,
                          -(self.translation @ self.rotation) / self.scale)


def umeyama(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None) -> Similarity:
    """Least-squares similarity with dst ~ s * src @ R.T + t.  src, dst (L, 3); weights (L,)."""
    w = np.ones(len(src)) if weights is None else np.asarray(weights, np.float64)
    w = w / w.sum()
    mu_s, mu_d = w @ src, w @ dst
    xs, xd = src - mu_s, dst - mu_d
    cov = (xd * w[:, None]).T @ xs
    u, sig, vt = np.linalg.svd(cov)
    d = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        d[2] = -1.0
    rot = (u * d) @ vt
    var_s = float(w @ (xs ** 2).sum(1))
    scale = float((sig * d).sum() / var_s) if var_s > 0 else 1.0
    return Similarity(scale, rot, mu_d - scale * mu_s @ rot.T)


def align_landmarks(src: np.ndarray, dst: np.ndarray, trim_percentile: float = 80.0,
                    rounds: int = 2) -> tuple[Similarity, np.ndarray]:
    """Similarity taking landmarks ``src`` (L, 3) onto ``dst`` (L, 3), robust to bad pairs.

    Fits on all finite pairs, then ``rounds`` times keeps the pairs whose residual is at most
    the ``trim_percentile``-th percentile and re-fits. Returns the transform and the (L,) bool
    inlier mask of the last fit.
    """
    ok = np.isfinite(src).all(1) & np.isfinite(dst).all(1)
    if ok.sum() < 4:
        raise LandmarkError(f"need at least 4 valid landmark pairs to align, found {ok.sum()}")
    keep = ok.copy()
    tf = umeyama(src[keep], dst[keep])
    for _ in range(rounds):
        res = np.full(len(src), np.inf)
        res[ok] = np.linalg.norm(tf.apply(src[ok]) - dst[ok], axis=1)
        thr = np.percentile(res[ok], trim_percentile)
        keep = ok & (res <= thr)
        if keep.sum() < 4:
            break
        tf = umeyama(src[keep], dst[keep])
    return tf, keep
