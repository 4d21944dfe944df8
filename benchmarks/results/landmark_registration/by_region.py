import sys
sys.path.insert(0, "benchmarks"); sys.path.insert(0, "benchmarks/results/landmark_registration")
import numpy as np
from detection_cases import CLASSES, CaseMaker, landmark_regions
from detection_suite import MM
from toporig_cli.data.anchors import ict_landmark_anchors
from toporig_cli.data.ict import load_ict
from toporig_cli.landmarks import detect_landmarks_full
from registered_landmarks import registered_landmarks
R = landmark_regions()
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
