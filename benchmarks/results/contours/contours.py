"""Lip and eye contours: the detector's, the fitted template's, or a blend (session 22).

    PYTHONPATH=benchmarks python benchmarks/results/contours/contours.py CLASS CACHE.pkl

Detects the detection suite's 12 cases of CLASS once (cached in CACHE.pkl), then refines them
with ``prior.refine`` three ways: contours kept as detected (``DETECTED`` as it was), moved like
every other landmark (only the irises kept), and each contour halfway or a quarter of the way
from the detected to the moved position; and as shipped (eye contours moved, lip contours
halfway, ``prior.refine.LIP_BLEND``, in every round). Prints the median of the per-head median errors (mm at
a 240 mm head height) and per region.
"""

from __future__ import annotations

import os
import pickle
import sys

import numpy as np

from detection_cases import CLASSES, CaseMaker, landmark_regions
from detection_suite import MM, plan
from toporig_cli.data.anchors import ict_landmark_anchors
from toporig_cli.data.ict import find_ict, load_ict
from toporig_cli.landmarks import detect_landmarks_full
from toporig_cli.landmarks.detect import LEFT_EYE_RING, RIGHT_EYE_RING
import toporig_cli.prior.refine as refine
from toporig_cli.prior.surface import closest_on_surface

CONTOURS = np.array(sorted(set(refine.LIP_CONTOURS) | set(RIGHT_EYE_RING.tolist())
                           | set(LEFT_EYE_RING.tolist())))
IRISES = np.arange(468, 478)


def cached_cases(cls: str, path: str) -> list:
    if not os.path.exists(path):
        model = load_ict(find_ict(None))
        maker = CaseMaker(model, ict_landmark_anchors(model))
        out = []
        for c, ident, k in plan(12, 48):
            if c == cls:
                case = maker.make(c, ident, np.random.default_rng([ident, k, CLASSES.index(c)]), k)
                out.append((case, detect_landmarks_full(case.vertices, case.faces,
                                                        **case.shading).landmarks))
        with open(path, "wb") as f:
            pickle.dump(out, f)
    with open(path, "rb") as f:
        return pickle.load(f)  # our own cache file, written above


def refined(case, points: np.ndarray, kept: np.ndarray) -> np.ndarray:
    old = refine.DETECTED, refine.LIP_BLEND
    refine.DETECTED, refine.LIP_BLEND = kept, 0.0
    try:
        return refine.refine_points(case.vertices, case.faces, points)[0]
    finally:
        refine.DETECTED, refine.LIP_BLEND = old


def main() -> None:
    cls, path = sys.argv[1], sys.argv[2]
    regions = landmark_regions()
    rows: dict[str, list] = {}
    for case, lm in cached_cases(cls, path):
        kept = refined(case, lm.points, np.r_[CONTOURS, IRISES])
        moved = refined(case, lm.points, IRISES)
        variants = {"contours detected": kept, "contours moved": moved}
        for w in (0.25, 0.5):
            p = kept.copy()
            mid = (1 - w) * kept[CONTOURS] + w * moved[CONTOURS]
            ok = np.isfinite(mid).all(1)
            f, b, _, _ = closest_on_surface(case.vertices, case.faces, mid[ok])
            p[CONTOURS[ok]] = np.einsum("mj,mjc->mc", b, case.vertices[case.faces[f]])
            variants[f"contours {w:.2f} of the way"] = p
        variants["shipped"] = refine.refine_points(case.vertices, case.faces, lm.points)[0]
        truth = case.to_ict(case.truth)
        for name, p in variants.items():
            e = np.linalg.norm(case.to_ict(p) - truth, axis=1)[:468] * MM
            rows.setdefault(name, []).append(
                [np.nanmedian(e)] + [np.nanmedian(e[np.array(ids)]) for ids in regions.values()])
    print(f"{cls}: median of per-head medians, mm | " + " ".join(regions))
    for name, r in rows.items():
        m = np.median(np.array(r), axis=0)
        print(f"{name:28s} {m[0]:.2f} | " + " ".join(f"{x:.2f}" for x in m[1:]))


if __name__ == "__main__":
    main()
