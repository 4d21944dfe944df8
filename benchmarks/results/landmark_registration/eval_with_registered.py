"""`toporig eval ...` with every data sample's landmarks replaced by ROUNDS (env, default 2)
rounds of ``registered_landmarks``, projected onto the sample's surface.

    ROUNDS=2 python benchmarks/results/landmark_registration/eval_with_registered.py \
        eval --data data_cache/build1 --split test --methods toporig,prior --out OUT
"""
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from registered_landmarks import registered_landmarks  # noqa: E402

from toporig_cli.eval import protocol  # noqa: E402
from toporig_cli.prior.surface import closest_on_surface  # noqa: E402

ROUNDS = int(os.environ.get("ROUNDS", "2"))
KEEP = os.environ.get("KEEP_CONTOURS") == "1"
"""KEEP_CONTOURS=1: the lip and eye contours (and irises) stay MediaPipe's."""
LIPS = [61, 146, 91, 181, 84, 17, 314, 405, 321, 375, 291, 185, 40, 39, 37, 0, 267, 269, 270,
        409, 78, 95, 88, 178, 87, 14, 317, 402, 318, 324, 308, 191, 80, 81, 82, 13, 312, 311,
        310, 415]
_sample_head = protocol.sample_head


def sample_head(sample):
    head = _sample_head(sample)
    if head.landmarks is None or not ROUNDS:
        return head
    pts = head.landmarks
    for _ in range(ROUNDS):
        pts, _ = registered_landmarks(head.vertices, head.faces, pts)
    ok = np.isfinite(pts).all(1)
    f, b, _, _ = closest_on_surface(head.vertices, head.faces, pts[ok])
    detected = head.landmarks
    head.landmarks = np.full_like(pts, np.nan)
    head.landmarks[ok] = np.einsum("mj,mjc->mc", b, head.vertices[head.faces[f]])
    if KEEP:
        from toporig_cli.landmarks.detect import LEFT_EYE_RING, RIGHT_EYE_RING

        keep = np.array(LIPS + list(RIGHT_EYE_RING) + list(LEFT_EYE_RING) + list(range(468, 478)))
        head.landmarks[keep] = detected[keep]
    return head


protocol.sample_head = sample_head
from toporig_cli.cli.app import main  # noqa: E402

sys.argv = ["toporig"] + sys.argv[1:]
main()
