import sys
sys.path.insert(0, "benchmarks"); sys.path.insert(0, "benchmarks/results/landmark_registration")
import numpy as np
from detection_cases import CLASSES, CaseMaker
from detection_suite import MM
from toporig_cli.data.anchors import ict_landmark_anchors
from toporig_cli.data.ict import load_ict
from toporig_cli.landmarks import detect_landmarks_full
from toporig_cli.landmarks.detect import RIGHT_EYE_RING, LEFT_EYE_RING
from registered_landmarks import registered_landmarks
R = {"lips": [61,146,91,181,84,17,314,405,321,375,291,185,40,39,37,0,267,269,270,409,78,95,88,178,87,14,317,402,318,324,308,191,80,81,82,13,312,311,310,415],
 "brows": [276,283,282,295,285,300,293,334,296,336,46,53,52,65,55,70,63,105,66,107],
 "oval": [10,338,297,332,284,251,389,356,454,323,361,288,397,365,379,378,400,377,152,148,176,149,150,136,172,58,132,93,234,127,162,21,54,103,67,109],
 "eyes": list(RIGHT_EYE_RING) + list(LEFT_EYE_RING)}
R["rest"] = sorted(set(range(468)) - set(sum(R.values(), [])))
R["all"] = list(range(468))
model = load_ict(None)
maker = CaseMaker(model, ict_landmark_anchors(model))
for cls in sys.argv[1].split(","):
    acc = {m: {k: [] for k in R} for m in ("mp", "reg1", "reg3", "hybrid1", "hybrid3")}
    for k in range(int(sys.argv[2])):
        ident = 1000 + k
        case = maker.make(cls, ident, np.random.default_rng([ident, k, CLASSES.index(cls)]), k)
        det = detect_landmarks_full(case.vertices, case.faces, **case.shading)
        pts = det.landmarks.points
        r1, _ = registered_landmarks(case.vertices, case.faces, pts)
        r2, _ = registered_landmarks(case.vertices, case.faces, r1)
        r3, _ = registered_landmarks(case.vertices, case.faces, r2)
        t = case.to_ict(case.truth)
        contours = np.array(R["lips"] + R["eyes"] + list(range(468, 478)))
        h1, h3 = r1.copy(), r3.copy()
        h1[contours], h3[contours] = pts[contours], pts[contours]
        for m, p in (("mp", pts), ("reg1", r1), ("reg3", r3), ("hybrid1", h1), ("hybrid3", h3)):
            e = np.linalg.norm(case.to_ict(p) - t, axis=1) * MM
            for r, idx in R.items():
                v = e[idx]; acc[m][r].append(v[np.isfinite(v)])
    for m in acc:
        print(cls, m, " ".join(f"{r} {np.median(np.concatenate(acc[m][r])):.2f}" for r in R), flush=True)
