"""The template's identity fitted to a head: ICT's identity modes, carried onto the template,
fitted to the head's landmarks and surface (part of the prior's step 1, before the TPS warp).

The TPS warp bends the template onto the landmarks, but between them, on cheeks, forehead and
chin, it keeps the template's own proportions, and the registration that follows can only pull
the skin along its normals. ICT's identity modes know how a face's parts move together, so a
template fitted in their span starts from the head's identity, and the warp and registration
only correct what the modes cannot say.

Stages of ``fit_identity`` (all in the template's frame):

1. ``landmarks``: ridge least squares of the mode weights on the landmark residuals.
2. ``surface``: a few rounds of closest points of the template's skin on the head, added to the
   landmark term (far matches dropped); the weights re-solved each round.

Measured with the bundled correction on top (``benchmarks/results/identity_fit``): on 10 val
identities of a 200-identity build, MAE 0.0918 -> 0.0871 mm on ICT topology and 0.0790 -> 0.0768
remeshed; on its 19 test identities 0.0971 -> 0.0970 and 0.0804 -> 0.0776 (better on 11 and 12
of them).

Dimension letters: M modes, N template vertices, L = 478 landmarks, V head vertices.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toporig_cli.prior.surface import TriangleIndex


@dataclass(frozen=True)
class IdentityConfig:
    """Settings of ``fit_identity`` (chosen on a built val split).

    Attributes:
        ridge: weight of |w|^2 per 1000 landmark coordinates (the modes are ICT's identity
            samples, about one standard deviation each).
        surface: weight of the surface term relative to the landmark term.
        rounds: closest-point rounds.
        stride: every ``stride``-th template skin vertex takes a closest point.
        reject: closest points farther than this x the round's median distance are dropped.
    """

    ridge: float = 0.3
    surface: float = 0.3
    rounds: int = 3
    stride: int = 4
    reject: float = 3.0


def fit_identity(template_v: np.ndarray, modes: np.ndarray, skin: np.ndarray,
                 template_lm: np.ndarray, mode_lm: np.ndarray, head_v: np.ndarray,
                 head_f: np.ndarray, head_lm: np.ndarray,
                 config: IdentityConfig = IdentityConfig()) -> np.ndarray:
    """(N, 3) template vertices with the identity that best fits the head.

    Args:
        template_v: (N, 3) template neutral; modes: (M, N, 3) identity modes on it.
        skin: (N,) bool template vertices that take closest points.
        template_lm: (L, 3) template landmarks; mode_lm: (M, L, 3) the modes at them.
        head_v, head_f: the head in the template's frame; head_lm: (L, 3) its landmarks there
            (NaN where missing).
    """
    ok = np.isfinite(head_lm).all(1) & np.isfinite(template_lm).all(1) \
        & np.isfinite(mode_lm).all((0, 2))
    m = len(modes)
    lm_a = mode_lm[:, ok].reshape(m, -1).T
    lm_b = (head_lm[ok] - template_lm[ok]).ravel()
    ridge = config.ridge * len(lm_b) / 1000.0 * np.eye(m)
    w = np.linalg.solve(lm_a.T @ lm_a + ridge, lm_a.T @ lm_b)
    sample = np.flatnonzero(skin)[::config.stride]
    sample_modes = modes[:, sample].reshape(m, -1).T
    index = TriangleIndex(head_v, head_f)
    for _ in range(config.rounds):
        x = template_v[sample] + (sample_modes @ w).reshape(-1, 3)
        face, bary, dist, _ = index.closest(x)
        near = np.repeat(dist <= config.reject * np.median(dist), 3)
        target = np.einsum("mj,mjc->mc", bary, head_v[head_f[face]])
        scale = np.sqrt(config.surface * len(lm_b) / max(int(near.sum()), 1))
        a = np.r_[lm_a, scale * sample_modes[near]]
        b = np.r_[lm_b, scale * (target - template_v[sample]).ravel()[near]]
        w = np.linalg.solve(a.T @ a + ridge, a.T @ b)
    return template_v + np.tensordot(w, modes, axes=1)
