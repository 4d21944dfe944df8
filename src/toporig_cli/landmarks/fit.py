"""How well lifted landmarks fit MediaPipe's canonical face: the false-face guard and the score
that ranks orientation candidates.

A similarity fit (Umeyama) of the lifted 3D landmarks to the template
(``detect.template_landmarks``) gives the residual relative to the template's size; the left/right
asymmetry of the fitted points (``SYMMETRY_WEIGHT``) breaks ties, and landmarks that did not land
count against a candidate. A refit on the best ``CORE_FRACTION`` of the points gives the core
residual and the rotation: a turned face whose far-side contour landed on the wrong surface
still gives the right frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from toporig_cli.landmarks.detect import mirror_index, template_landmarks

SYMMETRY_WEIGHT = 0.25
CORE_FRACTION = 0.7
MIN_FIT_POINTS = 200
"""A detection must lift at least this many of the 468 face points to be scored."""


def similarity_fit(src: np.ndarray, dst: np.ndarray
                   ) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares similarity ``dst ~ s * R @ src + t`` (Umeyama) of points (N, 3) -> (s, R
    (3, 3) proper rotation, t (3,))."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    cov = b.T @ a / len(src)
    u, sig, vt = np.linalg.svd(cov)
    d = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        d[2] = -1.0
    rot = u @ np.diag(d) @ vt
    var = (a ** 2).sum() / len(src)
    s = float((sig * d).sum() / var) if var > 0 else 1.0
    return s, rot, mu_d - s * rot @ mu_s


@dataclass
class FitScore:
    """How well lifted landmarks fit the template.

    Attributes:
        residual: RMS fit residual / template RMS radius (dimensionless).
        symmetry: RMS left/right asymmetry of the fitted points / template RMS radius.
        score: residual + SYMMETRY_WEIGHT * symmetry + missing-point penalty (lower is
            better; inf if unusable).
        scale, rotation, translation: the similarity mapping template -> world, refitted on
            the core points.
        count: number of face points used.
        core: RMS residual of the best ``CORE_FRACTION`` of the points after the refit.
        rank: ``score`` with ``core`` in place of ``residual``: how candidates are ranked.
    """

    residual: float
    symmetry: float
    score: float
    scale: float = 1.0
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    count: int = 0
    core: float = np.inf
    rank: float = np.inf


def score_landmarks(points: np.ndarray) -> FitScore:
    """Score lifted points (478, 3) (NaN where missing) against the template."""
    tmpl = template_landmarks()[:468]
    pts = points[:468]
    ok = np.isfinite(pts).all(1)
    if ok.sum() < MIN_FIT_POINTS:
        return FitScore(np.inf, np.inf, np.inf, count=int(ok.sum()))
    s, rot, t = similarity_fit(tmpl[ok], pts[ok])
    if not s > 0:
        return FitScore(np.inf, np.inf, np.inf, count=int(ok.sum()))
    radius = float(np.sqrt(((tmpl - tmpl.mean(0)) ** 2).sum(1).mean()))
    dist = np.linalg.norm((pts - t) @ rot / s - tmpl, axis=1)  # in the template frame
    residual = float(np.sqrt((dist[ok] ** 2).mean())) / radius
    core = ok & (dist <= np.quantile(dist[ok], CORE_FRACTION))
    s, rot, t = similarity_fit(tmpl[core], pts[core])
    if not s > 0:
        return FitScore(np.inf, np.inf, np.inf, count=int(ok.sum()))
    local = (pts - t) @ rot / s  # world -> template frame, (468, 3)
    core_res = float(np.sqrt(((local[core] - tmpl[core]) ** 2).sum(1).mean())) / radius
    mirror = mirror_index()[:468]
    both = ok & ok[mirror]
    asym = local[mirror] * np.array([-1.0, 1.0, 1.0]) - local
    symmetry = float(np.sqrt((asym[both] ** 2).sum(1).mean())) / radius if both.any() else np.inf
    missing = 0.5 * (1.0 - ok.mean())  # missing points count against the candidate
    return FitScore(residual, symmetry, residual + SYMMETRY_WEIGHT * symmetry + missing, s, rot,
                    t, int(ok.sum()), core_res, core_res + SYMMETRY_WEIGHT * symmetry + missing)
