"""Rigid eye gaze (App. C): each of the 8 eyeLook controls rotates an eye's vertices (and its
added parts) rigidly about its sphere centre (``rig.spheres``).

The network never predicts gaze (AU12-AU19). The eyes come from ``rig.eyes``; the lids'
motion is ``rig.lid_follow``.

Dimension letters: n vertices of one eye.

Left/right: ``_L`` is the subject's left; "In" turns toward the nose, "Out" away from it, from
the head axes (subject's left = up x forward), never from a MediaPipe index.
"""

from __future__ import annotations

import numpy as np

from toporig_cli.rig.eyes import Eye
from toporig_cli.rig.procedural_mouth import head_axes
from toporig_cli.rig.spheres import NEGLIGIBLE, gaze_rotation

DEFAULT_GAZE_MAX_DEG: dict[str, float] = {"up": 25.0, "down": 30.0, "in": 30.0, "out": 35.0}
"""Maximum rotation of each eyeLook control at weight 1, degrees. Human saccade ranges are larger
(~45-50 deg), but beyond ~30 deg the iris hides under the lids of an unrigged lid, so these keep
the iris visible; override per direction (``parse_gaze_max_deg``)."""


def gaze_directions(side: str, up: np.ndarray, forward: np.ndarray) -> dict[str, np.ndarray]:
    """Unit head-frame direction of each eyeLook control of one eye: "Up"/"Down" along +-up,
    "In" toward the nose (the midline), "Out" away from it."""
    left, u, _ = head_axes(up, forward)
    outward = left if side == "left" else -left
    return {"Up": u, "Down": -u, "In": -outward, "Out": outward}


def gaze_targets(eye_vertices: np.ndarray, center: np.ndarray, radius: float,
                 iris_center: np.ndarray, up: np.ndarray, forward: np.ndarray,
                 max_deg: dict[str, float] | None = None, *, side: str
                 ) -> dict[str, np.ndarray]:
    """The four eyeLook targets of one eye as (n, 3) deltas of its (n, 3) vertex positions.

    Args:
        eye_vertices: (n, 3) world positions of everything that rotates with this eye.
        center, iris_center: (3,) eyeball centre c and neutral iris centre p.
        radius: eyeball radius r.
        up, forward: (3,) head axes.
        max_deg: {"up", "down", "in", "out"} -> theta_max in degrees (missing keys take
            ``DEFAULT_GAZE_MAX_DEG``).
        side: "left" or "right", the subject's side of this eye (names get _L / _R).
    Returns:
        {"eyeLookDown_L": (n, 3), "eyeLookIn_L": ..., "eyeLookOut_L": ..., "eyeLookUp_L": ...}.
    """
    if side not in ("left", "right"):
        raise ValueError(f"side must be 'left' or 'right', got {side!r}")
    limits = {**DEFAULT_GAZE_MAX_DEG, **(max_deg or {})}
    pts = np.asarray(eye_vertices, float)
    c = np.asarray(center, float)
    u = np.asarray(iris_center, float) - c
    if np.linalg.norm(u) < NEGLIGIBLE:
        u = np.asarray(forward, float)
    u = u / np.linalg.norm(u)
    suffix = "_L" if side == "left" else "_R"
    out = {}
    for word, direction in gaze_directions(side, up, forward).items():
        rot, _ = gaze_rotation(u, direction, radius, limits[word.lower()])
        out[f"eyeLook{word}{suffix}"] = (pts - c) @ rot.T + c - pts
    return {name: out[name] for name in sorted(out)}


def eye_gaze_targets(eye: Eye, vertices: np.ndarray, up: np.ndarray, forward: np.ndarray,
                     max_deg: dict[str, float] | None = None
                     ) -> tuple[dict[str, np.ndarray], list[dict[str, np.ndarray]]]:
    """Gaze targets of one ``Eye``: deltas of its welded vertices (n, 3) per control, taken
    from the (V, 3) ``vertices``, and the same for each of ``eye.extras`` ((N_e, 3) each)."""
    args = (eye.center, eye.radius, eye.iris_center, up, forward, max_deg)
    welded = gaze_targets(vertices[eye.vertices], *args, side=eye.side)
    extras = [gaze_targets(e.positions, *args, side=eye.side) for e in eye.extras]
    return welded, extras


def parse_gaze_max_deg(spec: str | None) -> dict[str, float]:
    """Parse ``--gaze-max-deg``: "30" (every direction) or "up=25,down=30,in=30,out=35"."""
    limits = dict(DEFAULT_GAZE_MAX_DEG)
    if not spec:
        return limits
    try:
        if "=" not in spec:
            value = float(spec)
            return {k: _check_deg(value) for k in limits}
        for token in spec.split(","):
            if not token.strip():
                continue
            key, value = token.split("=", 1)
            key = key.strip().lower()
            if key not in limits:
                raise ValueError(f"unknown gaze direction {key!r} (use up, down, in, out)")
            limits[key] = _check_deg(float(value))
    except ValueError as exc:
        raise ValueError(f"--gaze-max-deg {spec!r}: {exc}") from None
    return limits


def _check_deg(value: float) -> float:
    if not (0.0 <= value <= 89.0):
        raise ValueError(f"angle {value} is outside 0-89 degrees")
    return value


# ---------------------------------------------------------------------------------------------
# Finding the eyes.


