"""The learned targets around the eyes (``hold_eyes``): the eyes still, and each blink drawing
its eye back with its lid kept off it.

A morph target moves the lid along a straight line, which cuts through the round eye halfway
down; so a blink draws its eye back along the eye's axis, rigidly, by about as little as takes
the lid's path out of the eye at the in-between weights (at most ``RECESS_MAX``), as a
real globe retracts a millimetre or two when the lids close (``blink_recess``). What the recess
leaves inside the drawn-back eye at full weight is pushed out over the lid
(``rig.lid_follow.blink_clear_of_eyes``): the less the lid is pushed, the more it keeps the
shape of the learned blink (pushed against the still eye, the lid of ``examples/head.glb`` stood
out as a raised plate with hard edges). The pushed lid's path is checked again, and the larger
of the two recesses kept.

Dimension letters: K controls, V welded vertices, n candidate lid vertices.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from toporig_cli.controls import BLINKS
from toporig_cli.rig.eyes import Eye
from toporig_cli.rig.lid_follow import (INSIDE_TOLERANCE, NEIGHBOURHOOD, TUCKED,
                                        blink_clear_of_eyes, exposed, eye_points, eye_triangles,
                                        ray_cast_surface, still_ids_of)
from toporig_cli.rig.lid_shut import shut_blinks

RECESS_MAX = 0.4
RECESS_STEP = 0.025
"""A blink draws its eye back along the eye's axis by up to ``RECESS_MAX`` radii at full weight,
in ``RECESS_STEP`` steps (``blink_recess``)."""
RECESS_WEIGHTS = np.linspace(0.1, 0.9, 9)
"""Blink weights at which the lid is checked against the drawn-back eye."""
RECESS_SLACK = 0.02
"""The recess is the smallest step whose total lid depth in the eye is within this fraction of
the deepest step's (more recess than that buys almost nothing)."""


@dataclass
class HeldEyes:
    """What ``hold_eyes`` did: the blinks' recesses, as ``blink_recesses``, and the share of
    its eye each rebuilt blink had left showing (``rig.lid_shut.shut_blinks``)."""

    recess: dict[str, tuple[int, np.ndarray]] = field(default_factory=dict)
    rebuilt: dict[str, float] = field(default_factory=dict)


def hold_eyes(learned: np.ndarray, controls: Sequence[str], eyes: Sequence[Eye],
              vertices: np.ndarray, faces: np.ndarray, rigid: np.ndarray | None = None,
              frame: tuple[np.ndarray, np.ndarray] | None = None) -> HeldEyes:
    """The learned targets (K, V, 3) for ``controls``, in place, as the rig ships them around
    the eyes: every eye's vertices still (they move only by gaze), each blink's eye drawn back
    (``blink_recesses``) and its lid kept off the drawn-back eye (``blink_clear_of_eyes``).
    With the head's (up, forward) ``frame``, a blink that, so held, leaves its eye showing is
    rebuilt from the learned one (``rig.lid_shut.shut_blinks``) and held again."""
    if not eyes:
        return HeldEyes()
    learned[:, still_ids_of(eyes, None)] = 0.0
    row = {c: i for i, c in enumerate(controls)}
    blinks = [c for c in BLINKS if c in row]
    carried = {c: learned[row[c]].copy() for c in blinks} if frame is not None else {}
    recess = _hold(learned, controls, eyes, vertices, faces, rigid)
    if not carried:
        return HeldEyes(recess)
    held = {c: (learned[row[c]], recess[c][1] if c in recess else np.zeros(3)) for c in blinks}
    rebuilt = shut_blinks(held, carried, eyes, vertices, faces, still_ids_of(eyes, rigid),
                          *frame)
    if not rebuilt:
        return HeldEyes(recess)
    names = list(rebuilt)
    again = np.stack([rebuilt[c][1] for c in names])
    recess = {c: x for c, x in recess.items() if c not in rebuilt}
    recess.update(_hold(again, names, eyes, vertices, faces, rigid))
    learned[[row[c] for c in names]] = again
    return HeldEyes(recess, {c: rebuilt[c][0] for c in names})


def _hold(learned: np.ndarray, controls: Sequence[str], eyes: Sequence[Eye],
          vertices: np.ndarray, faces: np.ndarray, rigid: np.ndarray | None
          ) -> dict[str, tuple[int, np.ndarray]]:
    """``hold_eyes`` for targets whose eyes are already still: the blinks' recesses and their
    lids pushed off the drawn-back eyes, in place; returns the recesses."""
    first = blink_recesses(learned, controls, eyes, vertices, faces, rigid)
    row = {c: i for i, c in enumerate(controls)}
    blinks = {c: learned[row[c]] for c in BLINKS if c in row}
    shifts = {c: first[c][1] for c in blinks if c in first}
    pushed = False
    for name, d in blink_clear_of_eyes(blinks, eyes, vertices, faces, rigid, shifts).items():
        pushed |= not np.array_equal(d, learned[row[name]])
        learned[row[name]] = d
    if not pushed:
        return first
    # the pushed lid's path may want more recess at the in-between weights; more recess only
    # takes the eye further from the shut lid
    again = blink_recesses(learned, controls, eyes, vertices, faces, rigid)
    return {c: max((x for x in (first.get(c), again.get(c)) if x is not None),
                   key=lambda x: float(np.linalg.norm(x[1])))
            for c in {**first, **again}}


def blink_recesses(learned: np.ndarray, controls: Sequence[str], eyes: Sequence[Eye],
                   vertices: np.ndarray, faces: np.ndarray, rigid: np.ndarray | None = None
                   ) -> dict[str, tuple[int, np.ndarray]]:
    """{blink control: (index into ``eyes``, (3,) rigid translation of that eye at full
    weight)} for the blinks among ``controls`` of the learned targets (K, V, 3), their eyes
    held still; blinks that need no recess are left out."""
    row = {c: i for i, c in enumerate(controls)}
    still_ids = still_ids_of(eyes, rigid)
    out = {}
    for e_i, eye in enumerate(eyes):
        name = "eyeBlink" + eye.suffix
        if name in row:
            shift = blink_recess(learned[row[name]], eye, vertices, faces, still_ids)
            if shift.any():
                out[name] = (e_i, shift)
    return out


def blink_recess(delta: np.ndarray, eye: Eye, vertices: np.ndarray, faces: np.ndarray,
                 still_ids: np.ndarray) -> np.ndarray:
    """(3,) how far a blink's still eye is drawn back at full weight, so its lid's straight
    path (``delta`` (V, 3)) goes (all but ``RECESS_SLACK`` of the way, within ``RECESS_MAX``)
    no deeper into it than allowed at ``RECESS_WEIGHTS``: a lid vertex outside the
    eye at neutral must stay outside; a margin tucked inside that the shut lid leaves uncovered
    (``exposed``) may be no deeper than its neutral depth shrunk linearly to zero at the shut
    weight (a lining the shut lid covers does not count). Only lid in front of the eye's
    equator counts: drawing the eye back takes it into the socket behind, which no one sees.
    Zero when the path clears the still eye."""
    v = np.asarray(vertices, float)
    c, r = eye.center, eye.radius
    pts = eye_points(eye, v)
    axis = np.asarray(eye.iris_center, float) - c
    if len(pts) < 4 or not np.linalg.norm(axis) > 1e-9 * r:
        return np.zeros(3)
    axis /= np.linalg.norm(axis)
    radius = ray_cast_surface(pts, eye_triangles(eye, faces, len(v)), c)
    cand = np.setdiff1d(np.flatnonzero(np.linalg.norm(v - c, axis=1) < NEIGHBOURHOOD * r),
                        still_ids)
    d = np.asarray(delta, float)[cand]
    moving = (np.linalg.norm(d, axis=1) > 1e-3 * r) & ((v[cand] - c) @ axis > 0.0)
    rel0, d = v[cand[moving]] - c, d[moving]
    if not len(rel0):
        return np.zeros(3)
    n0 = np.linalg.norm(rel0, axis=1)
    depth0 = radius(rel0 / n0[:, None]) - n0
    keep = depth0 <= TUCKED * r
    tucked = keep & (depth0 > INSIDE_TOLERANCE * r)
    ids = cand[moving][tucked]
    shut = rel0[tucked] + d[tucked]
    keep[tucked] = exposed(v + np.asarray(delta, float), faces, ids,
                            shut / np.maximum(np.linalg.norm(shut, axis=1), 1e-12)[:, None], r)
    rel0, d, depth0 = rel0[keep], d[keep], np.maximum(depth0[keep], 0.0)
    steps = np.arange(0.0, RECESS_MAX + 1e-9, RECESS_STEP) * r
    w = RECESS_WEIGHTS
    # lid positions relative to the drawn-back centre: (steps, weights, n, 3)
    rel = (rel0[None, None] + w[None, :, None, None] * d[None, None]
           + (steps[:, None] * w[None, :])[:, :, None, None] * axis)
    dist = np.linalg.norm(rel, axis=-1)
    depth = radius((rel / np.maximum(dist, 1e-12)[..., None]).reshape(-1, 3)).reshape(
        dist.shape) - dist
    allowed = (1.0 - w)[None, :, None] * depth0[None, None]
    total = np.maximum(depth - allowed, 0.0).sum(axis=(1, 2))
    if not total[0] > 0:
        return np.zeros(3)
    best = int(np.flatnonzero(total <= total.min() + RECESS_SLACK * (total[0] - total.min()))[0])
    return -steps[best] * axis
