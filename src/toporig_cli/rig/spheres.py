"""The gaze rotation of App. C (pure math, used by ``rig.eyes`` and ``rig.gaze``; the sphere fit
is ``core.geometry.fit_sphere``).

Dimension letters: n points.
"""

from __future__ import annotations

import numpy as np

NEGLIGIBLE = 1e-9


def rotation_between(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(3, 3) rotation taking unit u to unit v (Rodrigues, App. C):
    k = u x v, s = |k|, c = u.v, R = I + [k]x + [k]x^2 (1 - c) / s^2; identity when s ~ 0."""
    k = np.cross(u, v)
    s = float(np.linalg.norm(k))
    c = float(np.dot(u, v))
    if s < NEGLIGIBLE:
        if c > 0:
            return np.eye(3)
        # antiparallel: half-turn about any axis orthogonal to u
        axis = np.cross(u, [1.0, 0, 0] if abs(u[0]) < 0.9 else [0, 1.0, 0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + kx + kx @ kx * ((1 - c) / s ** 2)


def gaze_rotation(u: np.ndarray, direction: np.ndarray, radius: float, max_deg: float,
                  displacement: float | None = None) -> tuple[np.ndarray, float]:
    """The rotation of one gaze control (App. C).

    Args:
        u: (3,) unit neutral viewing direction (p - c) / |p - c|.
        direction: (3,) the control's semantic direction (e.g. head up); only its part tangent
            to the eyeball is used (a rotation cannot move the iris radially).
        radius: eyeball radius r.
        max_deg: theta_max.
        displacement: requested tangent iris displacement s (default r sin theta_max, the
            control at weight 1).
    Returns:
        R (3, 3) and theta (radians): s is clipped to +-r sin theta_max, theta = arcsin(s / r),
        and v = cos(theta) u + sin(theta) t with t the unit tangent direction, i.e. the paper's
        v = normalize(r u + dp_tan) with |dp_tan| = r tan(theta), so the iris turns by exactly
        theta; R maps u to v by Rodrigues.
    """
    u = np.asarray(u, float) / np.linalg.norm(u)
    d = np.asarray(direction, float)
    tan = d - np.dot(d, u) * u
    norm = float(np.linalg.norm(tan))
    theta_max = np.radians(max_deg)
    if norm < NEGLIGIBLE or radius <= 0 or theta_max <= 0:
        return np.eye(3), 0.0
    tan /= norm
    s = radius * np.sin(theta_max) if displacement is None else float(displacement)
    s_bar = float(np.clip(s, -radius * np.sin(theta_max), radius * np.sin(theta_max)))
    theta = float(np.arcsin(s_bar / radius))
    if abs(theta) < NEGLIGIBLE:
        return np.eye(3), 0.0
    v = np.cos(theta) * u + np.sin(theta) * tan
    return rotation_between(u, v), theta
