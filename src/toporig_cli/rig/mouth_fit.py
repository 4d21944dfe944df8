"""Fit the inserted inner mouth into the cavity the lips leave, at neutral and under the jaw.

Thin or closed lips, a narrow chin or a shallow mouth leave less room than the landmark-based
proportions of ``rig.procedural_mouth`` assume: teeth then stand out past the mouth corners and
the bag shows under the lower lip. The solid parts (teeth, gums, tongue) are narrowed and set
back together, the smallest change first, until no viewer sees them outside the lip opening
(``rig.cavity``), at neutral and at every jaw pose (the lower parts moved rigidly by the jaw,
the skin by that control's deltas, the opening by the lip landmarks). The bag, a dark lining,
is moved with them and then trimmed where it still shows. When no candidate hides the solid
parts at neutral, nothing is inserted.

Dimension letters: N vertices of a part, V/F skin, M points of the lip loop.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from toporig_cli.core.geometry import vertex_normals
from toporig_cli.rig.cavity import Skin, sample_points
from toporig_cli.rig.targets import ExtraPrimitive

log = logging.getLogger(__name__)

SETBACKS = (0.0, 0.03, 0.06, 0.1, 0.15, 0.2, 0.25, 0.3)
"""How far the solid parts are set back, in mouth widths."""
NARROWING = (1.0, 0.93, 0.86, 0.79, 0.72, 0.65, 0.58)
"""Scales of the solid parts about the arch centre (all three axes)."""
FIT_MARGIN = 1.02
"""Each solid part is tested this much larger (about its centre) than it is inserted: the skin
may cut between the tested points."""
ARCH_CENTER_BEHIND = 0.45
"""The scaling pivot behind the inner-lip midpoint, in mouth widths (the arch's middle)."""


@dataclass
class JawPose:
    """One jaw control at weight 1: the skin and the lip loop moved, and the jaw's motion.

    Attributes:
        skin: the skin deformed by the control, with the moved lip loop as its opening.
        rotation, translation: (3, 3), (3,) the lower jaw's rigid motion.
    """

    skin: Skin
    rotation: np.ndarray
    translation: np.ndarray


@dataclass
class MouthFit:
    """The outcome: the fitted parts (empty when none fits), the transform and a note."""

    parts: list[ExtraPrimitive]
    setback: float
    scale: float
    note: str


def _moved(part: ExtraPrimitive, pose: JawPose | None) -> np.ndarray:
    if pose is None:
        return part.positions
    q = part.positions
    w = part.jaw_weight[:, None]
    return q + w * (q @ pose.rotation.T + pose.translation - q)


def _transformed(part: ExtraPrimitive, pivot: np.ndarray, forward: np.ndarray, scale: float,
                 setback: float) -> ExtraPrimitive:
    pos = pivot + scale * (part.positions - pivot) - setback * forward
    return replace(part, positions=pos, normals=vertex_normals(pos, part.triangles))


def _exposed_count(parts: Sequence[ExtraPrimitive], skin: Skin, pose: JawPose | None,
                   first: bool = False) -> int:
    view = skin if pose is None else pose.skin
    pts = []
    for p in parts:
        q = sample_points(_moved(p, pose), p.triangles)
        centre = q.mean(0)
        pts.append(centre + FIT_MARGIN * (q - centre))
    return int(view.exposed(np.concatenate(pts), first).sum())


def fit_mouth(parts: list[ExtraPrimitive], skin: Skin, poses: Sequence[JawPose],
              origin: np.ndarray, forward: np.ndarray, width: float) -> MouthFit:
    """Narrow and set back the solid parts until hidden, then trim the bag (module doc).

    Args:
        parts: the inner mouth in world space (``build_inner_mouth``'s parts; role
            "mouth_bag" is trimmed, the rest are solid).
        skin: the neutral skin with the inner-lip loop as its opening.
        poses: the jaw controls to check.
        origin, forward: the inner-lip midpoint (3,) and the head's forward axis (3,).
        width: the mouth width W (the unit of ``SETBACKS``).
    """
    f = np.asarray(forward, float) / np.linalg.norm(forward)
    pivot = np.asarray(origin, float) - ARCH_CENTER_BEHIND * width * f
    solid = [p for p in parts if p.role != "mouth_bag"]
    bag = [p for p in parts if p.role == "mouth_bag"]
    candidates = sorted(((b, s) for b in SETBACKS for s in NARROWING),
                        key=lambda c: (c[0] / SETBACKS[-1] + (1 - c[1]) / (1 - NARROWING[-1]),
                                       c[0]))
    shaped: dict[int, list[ExtraPrimitive]] = {}

    def solid_at(c: int) -> list[ExtraPrimitive]:
        if c not in shaped:
            back, scale = candidates[c]
            shaped[c] = [_transformed(p, pivot, f, scale, back * width) for p in solid]
        return shaped[c]

    fallback = None
    views: list[JawPose | None] = [None, *poses]
    order = list(range(len(views)))  # the view that last showed a candidate is tried first
    neutral_shown: dict[int, bool] = {}
    for c, (back, scale) in enumerate(candidates):
        shown = next((v for v in order
                      if _exposed_count(solid_at(c), skin, views[v], first=True)), None)
        if shown is None:
            fallback = (back, scale, solid_at(c), 0)
            break
        if shown == 0 or order.index(shown) > order.index(0):  # neutral was tried: known
            neutral_shown[c] = shown == 0
        order.remove(shown)
        order.insert(0, shown)
    if fallback is None:  # none hidden at every jaw pose: of those hidden at neutral, the one
        for c, (back, scale) in enumerate(candidates):  # showing the fewest points
            if c not in neutral_shown:
                neutral_shown[c] = bool(_exposed_count(solid_at(c), skin, None, first=True))
            if neutral_shown[c]:
                continue
            worst = sum(_exposed_count(solid_at(c), skin, pose) for pose in poses)
            if fallback is None or worst < fallback[3]:
                fallback = (back, scale, solid_at(c), worst)
    if fallback is None:
        return MouthFit([], np.nan, np.nan, "not inserted: no inner mouth fits behind the lips")
    back, scale, moved, worst = fallback
    note = f"set back {back:.2f} W, scaled {scale:.2f}"
    if worst:
        note += f"; {worst} points show at jaw poses"
        log.warning("inner mouth: %s", note)
    fitted = []
    for p in parts:
        if p.role != "mouth_bag":
            fitted.append(moved[solid.index(p)])
            continue
        q = _transformed(p, pivot, f, scale, back * width)
        keep, tris = _trim(q, skin, poses)
        if len(tris) == 0:
            continue
        pos = q.positions[keep]
        fitted.append(replace(q, positions=pos, triangles=tris,
                              normals=vertex_normals(pos, tris),
                              colors=None if q.colors is None else q.colors[keep],
                              jaw_weight=q.jaw_weight[keep]))
    if len(bag) and not any(p.role == "mouth_bag" for p in fitted):
        note += "; bag trimmed away"
    return MouthFit(fitted, back, scale, note)


def _trim(part: ExtraPrimitive, skin: Skin, poses: Sequence[JawPose]
          ) -> tuple[np.ndarray, np.ndarray]:
    """Keep the triangles hidden at neutral and at every pose."""
    tris = part.triangles
    n = len(part.positions)
    bad = np.zeros(len(tris), bool)
    for pose in (None, *poses):
        view = skin if pose is None else pose.skin
        pts = sample_points(_moved(part, pose), tris)
        hit = view.exposed(pts)
        bad |= hit[tris].any(1) | hit[n:]
    kept = tris[~bad]
    used = np.zeros(n, bool)
    used[kept] = True
    return np.flatnonzero(used), (np.cumsum(used) - 1)[kept]
