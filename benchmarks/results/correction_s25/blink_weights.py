"""How MediaPipe's classifier reads a blink at partial weights: rise and rank of eyeBlink_L/R at
weight 0.5-1.0 and the share of the eye a front view still sees.

    python blink_weights.py RIGGED.glb eyeBlink_R,eyeBlink_L
"""
import sys
import numpy as np
from toporig_cli.eval import check as ck
from toporig_cli.landmarks.camera import frame_mesh
from toporig_cli.eval.lid_closure import blinks_left_open
rig = ck.load_rig(sys.argv[1])
lm = rig.landmarks
cam = frame_mesh(rig.vertices, lm.up, lm.forward, width=ck.RENDER_SIZE, height=ck.RENDER_SIZE,
                 margin=ck.FACE_MARGIN, focus=lm.points[lm.valid])
for n in sys.argv[2].split(","):
    i = rig.names.index(n)
    ws = [0.5, 0.7, 0.8, 0.9, 0.95, 1.0]
    d = np.stack([w * rig.deltas[i] for w in ws])
    rows = ck.check_targets(rig.vertices, rig.faces, [n] * len(ws), d, cam, rig.face_height,
                            ck.DEAD_FRACTION, rig.shading, rests=[None] * len(ws))
    shut = [blinks_left_open(rig.welded, lm, [n], d[j:j+1]).get(n) for j in range(len(ws))]
    for w, r, s in zip(ws, rows, shut):
        print(n, w, f"open {s:.2f}", f"rise {r.rise:+.3f} rank {r.rank}", r.top, r.status)
