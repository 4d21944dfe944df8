"""Identity synthesis: ICT PCA identities, stylizing non-rigid warps, global scale, pose, units.

Dimension letters: V vertices of the ICT model, K = 53 expression controls, N points.

Every warp is a smooth map ``R^3 -> R^3`` evaluated on points, so it is applied identically to the
neutral and to every expression shape: the warped delta is ``warp(n + d) - warp(n)`` (first order:
``J d``), exactly zero where ``d`` is zero, and consistent across controls by construction.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from toporig_cli.data.ict import ICTModel

UNITS: dict[str, float] = {"mm": 10.0, "cm": 1.0, "m": 0.01}
"""Scale from ICT centimetres to each output unit."""


@dataclass
class Identity:
    """A sampled identity on ICT topology, in the ICT frame (cm, Y up, +Z forward).

    Attributes:
        neutral: (V, 3) float64 warped neutral.
        deltas: (K, V, 3) float32 warped expression deltas, ``controls.ICT_NAMES`` order.
        coeffs: (I,) float64 PCA coefficients used.
        params: JSON-able record of the warps applied.
    """

    neutral: np.ndarray
    deltas: np.ndarray
    coeffs: np.ndarray
    params: dict = field(default_factory=dict)


# ---------------------------------------------------------------------------------------------
# Elementary smooth warps (all take and return (..., N, 3) float64)

def bulge(points: np.ndarray, center: np.ndarray, radius: float, amount: float,
          axes: np.ndarray | None = None) -> np.ndarray:
    """Local radial scaling: ``x + amount * A (x - c) exp(-|x - c|^2 / 2 r^2)``.

    Invertible for ``-1 < amount < 2.7`` (isotropic). ``axes`` (3,) weights the scaling per axis.
    """
    d = points - center
    g = np.exp(-np.einsum("...i,...i->...", d, d) / (2.0 * radius * radius))[..., None]
    scale = amount if axes is None else amount * np.asarray(axes, np.float64)
    return points + scale * d * g


def push(points: np.ndarray, center: np.ndarray, radius: float,
         offset: np.ndarray) -> np.ndarray:
    """Gaussian translation bump ``x + t exp(-|x - c|^2 / 2 r^2)`` (invertible if |t| < 1.6 r)."""
    d = points - center
    g = np.exp(-np.einsum("...i,...i->...", d, d) / (2.0 * radius * radius))[..., None]
    return points + np.asarray(offset, np.float64) * g


def smoothstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def widen_below(points: np.ndarray, y0: float, y1: float, center_x: float,
                factor: float) -> np.ndarray:
    """Scale x about ``center_x`` by ``factor`` below height ``y1``, fading out towards ``y0``
    (``y0 > y1``): a wider or narrower jaw. Jacobian is triangular with diagonal > 0."""
    w = smoothstep((y0 - points[..., 1]) / max(y0 - y1, 1e-9))
    out = points.copy()
    out[..., 0] = center_x + (points[..., 0] - center_x) * (1.0 + (factor - 1.0) * w)
    return out


@dataclass
class Warp:
    """A composition of elementary warps, recorded so it can be re-applied and logged."""

    ops: list[tuple[str, dict]] = field(default_factory=list)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        out = np.asarray(points, np.float64)
        for name, kw in self.ops:
            out = _OPS[name](out, **kw)
        return out

    def describe(self) -> list[dict]:
        return [{"op": n, **{k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v)
                             for k, v in kw.items()}} for n, kw in self.ops]


_OPS = {"bulge": bulge, "push": push, "widen_below": widen_below}


def random_warp(rng: np.random.Generator, model: ICTModel, neutral: np.ndarray,
                strength: float = 1.0) -> Warp:
    """Sample a stylizing warp anchored on the identity's own landmarks.

    Each effect is drawn independently: big/small eyes, wide/narrow jaw, long nose, small or big
    chin, cartoon cranium scale, plus a few random smooth RBF bumps. ``strength`` scales them.
    """
    lm = neutral[model.landmarks68]
    s = strength
    ops: list[tuple[str, dict]] = []
    eyes = lm[36:48].reshape(2, 6, 3).mean(axis=1) - np.array([0.0, 0.0, 0.8])
    if rng.random() < 0.5:  # big (or small) eyes, mostly symmetric
        a = rng.uniform(-0.15, 0.45) * s
        for e in eyes:
            ops.append(("bulge", {"center": e, "radius": float(rng.uniform(1.6, 2.4)),
                                  "amount": float(a * rng.uniform(0.9, 1.1))}))
    if rng.random() < 0.5:  # wide or narrow jaw
        y_mouth = float(lm[48:60, 1].mean())
        ops.append(("widen_below", {"y0": y_mouth + 2.0, "y1": y_mouth - 3.0, "center_x": 0.0,
                                    "factor": float(np.exp(rng.uniform(-0.12, 0.2) * s))}))
    if rng.random() < 0.4:  # long / upturned nose
        tip = lm[30]
        ops.append(("push", {"center": tip, "radius": float(rng.uniform(1.2, 2.0)),
                             "offset": np.array([0.0, rng.uniform(-0.3, 0.15),
                                                 rng.uniform(-0.2, 0.8)]) * s}))
    if rng.random() < 0.4:  # small or big chin
        ops.append(("bulge", {"center": lm[8] - np.array([0.0, 0.0, 1.0]),
                              "radius": float(rng.uniform(2.0, 3.0)),
                              "amount": float(rng.uniform(-0.3, 0.25) * s)}))
    if rng.random() < 0.35:  # cartoon cranium scale
        top = np.array([0.0, float(neutral[:, 1].max()) - 6.0, float(lm[:, 2].mean()) - 8.0])
        ops.append(("bulge", {"center": top, "radius": float(rng.uniform(6.0, 9.0)),
                              "amount": float(rng.uniform(-0.15, 0.3) * s)}))
    lo, hi = neutral.min(axis=0), neutral.max(axis=0)
    for _ in range(int(rng.integers(0, 5))):  # random smooth bumps
        r = float(rng.uniform(2.0, 6.0))
        ops.append(("push", {"center": rng.uniform(lo, hi),
                             "offset": rng.normal(0.0, 0.12 * r, 3) * s, "radius": r}))
    return Warp(ops)


def apply_warp(warp: Warp, neutral: np.ndarray,
               deltas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Warp a neutral (V, 3) and its deltas (K, V, 3) consistently.

    Returns the warped neutral (V, 3) float64 and deltas ``warp(n + d) - warp(n)`` (K, V, 3)
    float32; a zero delta stays exactly zero.
    """
    wn = warp(neutral)
    out = np.empty(deltas.shape, np.float32)
    for k in range(deltas.shape[0]):  # one control at a time keeps memory at (V, 3)
        moved = np.any(deltas[k] != 0, axis=1)
        out[k] = 0.0
        if moved.any():
            p = neutral[moved] + deltas[k][moved].astype(np.float64)
            out[k][moved] = (warp(p) - wn[moved]).astype(np.float32)
    return wn, out


def sample_identity(model: ICTModel, rng: np.random.Generator, coeff_scale: float = 1.0,
                    warp_strength: float = 1.0, warp_prob: float = 0.8) -> Identity:
    """A random PCA identity (coefficients N(0, 1) x ``coeff_scale``), usually stylized by a
    random warp applied to the neutral and every expression."""
    num_modes = model.identity_modes.shape[0]
    coeffs = rng.normal(0.0, 1.0, num_modes) * coeff_scale
    neutral = model.neutral + np.tensordot(coeffs, model.identity_modes, axes=1)
    params: dict = {"coeff_scale": coeff_scale}
    if rng.random() < warp_prob:
        warp = random_warp(rng, model, neutral, warp_strength)
        neutral, deltas = apply_warp(warp, neutral, model.expressions)
        params["warp"] = warp.describe()
    else:
        deltas = model.expressions.copy()
        params["warp"] = []
    return Identity(neutral=neutral, deltas=deltas, coeffs=coeffs, params=params)


# ---------------------------------------------------------------------------------------------
# Global affine: anisotropic scale, rigid pose, units

@dataclass
class Placement:
    """``x -> units * R diag(scale) x + t``; deltas map by the linear part.

    Attributes:
        linear: (3, 3) float64 full linear map; rotation: (3, 3); translation: (3,).
        unit: "mm" | "cm" | "m".
    """

    linear: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    unit: str

    @property
    def up(self) -> np.ndarray:
        return self.rotation[:, 1].copy()

    @property
    def forward(self) -> np.ndarray:
        return self.rotation[:, 2].copy()

    def points(self, p: np.ndarray) -> np.ndarray:
        """(..., N, 3) -> (..., N, 3) placed points."""
        return p @ self.linear.T + self.translation

    def vectors(self, d: np.ndarray) -> np.ndarray:
        """(..., N, 3) -> (..., N, 3) placed displacements."""
        return d @ self.linear.T.astype(d.dtype)

    def describe(self) -> dict:
        return {"linear": self.linear.tolist(), "translation": self.translation.tolist(),
                "unit": self.unit}


def random_rotation(rng: np.random.Generator, upright_prob: float = 0.5) -> np.ndarray:
    """(3, 3) rotation: near-upright (tilts under ~20 deg, any yaw) or uniformly random."""
    if rng.random() < upright_prob:
        yaw = rng.uniform(-np.pi, np.pi)
        tilt = rng.normal(0.0, 0.15, 2)
        return _rot_y(yaw) @ _rot_x(tilt[0]) @ _rot_z(tilt[1])
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def random_placement(rng: np.random.Generator, aniso_sigma: float = 0.07) -> Placement:
    """Random anisotropic scale (log-normal per axis), rigid pose and output unit."""
    unit = str(rng.choice(list(UNITS), p=[0.4, 0.3, 0.3]))
    scale = np.exp(rng.normal(0.0, aniso_sigma, 3))
    rot = random_rotation(rng)
    linear = UNITS[unit] * rot @ np.diag(scale)
    translation = rng.normal(0.0, 20.0, 3) * UNITS[unit]
    return Placement(linear=linear, rotation=rot, translation=translation, unit=unit)
