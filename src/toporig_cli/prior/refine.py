"""Detected landmarks refined by the template fitted onto the head's surface.

MediaPipe places its landmarks from a render, with human proportions in mind: on a faceted
low-poly head, a caricature or a plain bust its brows, face oval, nose and cheeks sit off the
geometry. ``prior.expressions.fit_to_head`` warps the template onto those landmarks and then
registers its skin onto the head's surface. The template's own landmarks, read off that fitted
template and dropped onto the head, follow the surface where the detector did not.

The irises stay as detected (``DETECTED``). The lip contours go halfway between the detector's
and the fitted template's (``LIP_BLEND``); the eye contours are the template's. On the same
cached detections (``benchmarks/results/contours``, 12 cases per class, median of the per-head
medians), lips detected / registered / halfway: axis-aligned 1.50 / 1.93 / 1.43 mm, turned
low-poly caricatures 2.59 / 2.05 / 1.98; eye contours detected / registered: 1.65 / 1.25 and
2.67 / 1.98. No moved landmark sits on a lash card (``landmark_surface``).

Measured (``benchmarks/results/landmark_registration``), median error against the detection
suite's carried answer, 4 cases per class: axis-aligned 1.81 -> 1.49 mm, decimated 2.66 ->
1.95, caricature 2.83 -> 2.42, turned low-poly caricatures 3.61 -> 3.01. The fit is run
once per ``REFINE_STEPS`` entry, each from the landmarks the one before moved.

A head with big eyeballs is fitted in the shape it was detected in, its eye regions shrunk to
human proportions (``landmarks.eye_scale``), and the moved landmarks are read back on its own
surface (``_fitting_shape``).
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from toporig_cli.landmarks.eye_scale import human_eyed
from toporig_cli.landmarks.schema import LandmarkSet
from toporig_cli.prior.expressions import PriorConfig, fit_to_head
from toporig_cli.prior.register import RegisterConfig
from toporig_cli.prior.surface import closest_on_surface
from toporig_cli.prior.template import LASHES, Template, bundled_template

if TYPE_CHECKING:
    from toporig_cli.core.asset import Asset
    from toporig_cli.core.weld import WeldedMesh
    from toporig_cli.landmarks.pipeline import LandmarkDetection

LIP_CONTOURS = (61, 146, 91, 181, 84, 17, 314, 405, 321, 375, 291, 185, 40, 39, 37, 0, 267,
                269, 270, 409, 78, 95, 88, 178, 87, 14, 317, 402, 318, 324, 308, 191, 80, 81,
                82, 13, 312, 311, 310, 415)
"""MediaPipe's outer and inner lip contours."""
LIP_BLEND = 0.5
"""Weight of the detector's lip contours against the fitted template's."""
DETECTED = np.arange(468, 478)
"""Landmarks kept as detected: the irises."""
REFINE_CONFIG = PriorConfig(register=RegisterConfig(stiffness=RegisterConfig().stiffness[:2]))
"""The fit the landmarks are read off: the prior's, with only the two stiffest of its four
registration rounds (half its closest points and factorizations, about 0.9 s on a 100k-face
head). The prior's own fit starts again from the refined landmarks, so the looser rounds are
left to it: on the test split, ICT topology 0.09368 -> 0.09389 mm MAE and remeshed 0.07756 ->
0.07772 (``benchmarks/results/speed``, session 19); the detection suite's medians rose
0.00-0.03 mm, 0.06 on the turned low-poly caricatures
(``benchmarks/results/detection_suite_session19_refine2_compare.md``)."""
REFINE_STEPS: tuple[float, ...] = (1.5, 1.5, 1.0)
"""One fit per entry, each from the landmarks the one before moved, so the detector's own
landmarks weigh less each round and the surface more; each round moves them this fraction of
the way to the fitted template's (1: all the way). The rounds converge like a fixed-point
iteration, so the first ones overshoot, and the last lands on its own read-off. Detection
suite, 12 cases per class, median of the per-head median errors, 1 / 2 / 3 rounds of 1 (contours
kept as detected): axis-aligned 1.31 / 1.21 / 1.16 mm, turned low-poly caricatures 2.45 / 2.21 /
2.11 (``benchmarks/results/detection_suite_session21*``). With the contours as now, pooled over
the same cached detections (``benchmarks/results/refine_steps``), four rounds of 1 against
these three: axis-aligned 1.142 / 1.137, decimated 1.429 / 1.424, caricature 1.705 / 1.707,
turned low-poly caricatures 1.978 / 1.975; three rounds of 1.4 gave 1.161 / 1.441 / 1.719 /
1.981, of 1.7 turned low-poly 2.124; two rounds (1.5, 1) 2.087. A round costs 1.3-1.7 s on the
2-core box, nearly whatever the head's size."""


def refine_points(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray,
                  template: Template | None = None, config: PriorConfig = REFINE_CONFIG,
                  steps: tuple[float, ...] = REFINE_STEPS
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(L, 3) ``points`` (MediaPipe-478 on the surface, NaN where missing) with every landmark
    outside ``DETECTED`` moved to the template's own (the lip contours halfway there,
    ``LIP_BLEND``), read off the template fitted onto the head (align, warp, register) and
    dropped onto its surface, lash cards aside (``landmark_surface``), by closest point. Each
    round, one per ``steps`` entry, starts from the landmarks the one before moved and moves
    them that fraction of the way (``REFINE_STEPS``; none leaves them as given). Returns the
    points, and the moved ones' mask (L,), faces (M,) and barycentrics (M, 3)."""
    tmpl = template if template is not None else bundled_template()
    faces = np.asarray(faces, np.int64)
    verts = np.asarray(vertices, np.float64)
    points = np.array(points, np.float64)
    shape, detected = _fitting_shape(verts, faces, points)
    at = detected.copy()
    face, bary = np.zeros(len(points), np.int64), np.zeros((len(points), 3))
    move = np.zeros(len(points), bool)
    movable = np.isfinite(points).all(1)
    movable[DETECTED[DETECTED < len(points)]] = False
    lips = np.array(LIP_CONTOURS)
    lips = lips[lips < len(points)]
    for step in steps:
        fit = fit_to_head(shape, faces, at, tmpl, config)
        goal = fit.to_template.inverse().apply(tmpl.anchors.evaluate(fit.template))
        goal[lips] = LIP_BLEND * detected[lips] + (1.0 - LIP_BLEND) * goal[lips]
        move = movable & np.isfinite(goal).all(1)
        goal[move] = at[move] + step * (goal[move] - at[move])
        face[move], bary[move], _, _ = closest_on_surface(
            shape, faces, goal[move], allowed=landmark_surface(faces, fit.head_group))
        at[move] = np.einsum("mj,mjc->mc", bary[move], shape[faces[face[move]]])
    points[move] = np.einsum("mj,mjc->mc", bary[move], verts[faces[face[move]]])
    return points, move, face[move], bary[move]


def _fitting_shape(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The head shape the template is fitted onto and the landmarks on it: a big-eyed head
    with its eye regions shrunk to human proportions (``landmarks.eye_scale``, as it was
    detected), the landmarks carried along by their triangle and barycentrics; any other
    head as it is. Measured on the same detections of 8 eye-bulge cases of the detection
    suite (4 identities, caricature and low-poly caricature turned): fitted in the given shape,
    median 2.51 mm; in the shrunk one 2.19, better on each of the 8."""
    shrunk = human_eyed(vertices, faces, points)
    if shrunk is None:
        return vertices, points
    found = np.isfinite(points).all(1)
    face, bary, _, _ = closest_on_surface(vertices, faces, points[found])
    at = np.full_like(points, np.nan)
    at[found] = np.einsum("mj,mjc->mc", bary, shrunk[0][faces[face]])
    return shrunk[0], at


def landmark_surface(faces: np.ndarray, head_group: np.ndarray) -> np.ndarray | None:
    """(F,) bool: the faces a moved landmark may sit on, all but the lash cards'
    (``head_group``, per vertex, is the template part each head vertex takes), so a lid contour
    under the lashes lands on the lid; None when there are no lash cards (or nothing else)."""
    cards = head_group[faces[:, 0]] == LASHES
    return ~cards if cards.any() and not cards.all() else None


def refine_landmarks(mesh: WeldedMesh, landmarks: LandmarkSet) -> LandmarkSet:
    """``refine_points`` of a LandmarkSet on the welded mesh it was lifted onto."""
    points, move, face, bary = refine_points(mesh.vertices, mesh.faces, landmarks.points)
    out_face, out_bary = landmarks.face.copy(), landmarks.bary.copy()
    out_face[move], out_bary[move] = face, bary
    return replace(landmarks, points=points, face=out_face, bary=out_bary)


def detect_refined(asset: Asset, mesh: WeldedMesh, up: np.ndarray | None = None,
                   forward: np.ndarray | None = None) -> LandmarkDetection:
    """``landmarks.pipeline.detect_asset_landmarks`` with its landmarks refined: the landmarks
    every command uses for a head it detects them on."""
    from toporig_cli.landmarks.pipeline import detect_asset_landmarks

    det = detect_asset_landmarks(asset, mesh, up=up, forward=forward)
    return replace(det, landmarks=refine_landmarks(mesh, det.landmarks))
