"""Cache raw detections of suite cases (classes from argv) to scratch/car/det_<cls>.npz."""
import sys, time
sys.path.insert(0, "benchmarks")
import numpy as np
from detection_cases import CLASSES, CaseMaker
from toporig_cli.data.anchors import ict_landmark_anchors
from toporig_cli.data.ict import load_ict
from toporig_cli.landmarks import detect_landmarks_full
model = load_ict(None)
maker = CaseMaker(model, ict_landmark_anchors(model))
n = int(sys.argv[2])
for cls in sys.argv[1].split(","):
    out = {}
    for k in range(n):
        ident = 1000 + k
        case = maker.make(cls, ident, np.random.default_rng([ident, k, CLASSES.index(cls)]), k)
        t = time.time()
        det = detect_landmarks_full(case.vertices, case.faces, **case.shading)
        out[f"pts{k}"] = det.landmarks.points
        print(cls, k, case.name, f"{time.time()-t:.1f}s", flush=True)
    np.savez(f"scratch/car/det_{cls.replace(' ', '_')}.npz", **out)
