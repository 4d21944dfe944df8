"""How far each refinement round moves the landmarks (``prior.refine.REFINE_STEPS``), session 23.

    PYTHONPATH=benchmarks python benchmarks/results/refine_steps/steps.py CLASS CACHE.pkl \
        "1,1,1,1" "1.5,1.5,1" ...

Detects the detection suite's 12 cases of CLASS once (cached in CACHE.pkl, as
``contours/contours.py`` caches them), then refines them with each step schedule given (one
round per number). Prints, per schedule, the pooled median error over all landmarks, the median
of the per-head medians over the 468 face landmarks and per region (mm at a 240 mm head
height), and the seconds per head.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "contours"))

from contours import cached_cases  # noqa: E402
from detection_cases import landmark_regions  # noqa: E402
from detection_suite import MM  # noqa: E402
from toporig_cli.prior.refine import refine_points  # noqa: E402


def main() -> None:
    cls, path, *schedules = sys.argv[1:]
    cases = cached_cases(cls, path)
    regions = landmark_regions()
    for text in schedules:
        steps = tuple(float(x) for x in text.split(","))
        pooled, medians, per_region, seconds = [], [], {k: [] for k in regions}, []
        for case, det in cases:
            t0 = time.perf_counter()
            points = refine_points(case.vertices, case.faces, det.points, steps=steps)[0]
            seconds.append(time.perf_counter() - t0)
            err = np.linalg.norm(case.to_ict(points) - case.to_ict(case.truth), axis=1) * MM
            ok = np.isfinite(err)
            pooled.append(err[ok])
            ok[468:] = False
            medians.append(np.median(err[ok]))
            for k, ids in regions.items():
                per_region[k].append(np.nanmedian(err[np.array(ids)]))
        print(f"{cls} | {text} | pooled {np.median(np.concatenate(pooled)):.3f} | "
              f"median {np.median(medians):.2f} | "
              + " ".join(f"{k} {np.median(v):.2f}" for k, v in per_region.items())
              + f" | {np.mean(seconds):.1f} s/head", flush=True)


if __name__ == "__main__":
    main()
