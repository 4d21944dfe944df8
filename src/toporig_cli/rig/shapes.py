"""Mesh builders for the parts the rig adds (pure functions in local frames; callers place
them): spheres (eyeballs, tongue, bag), rounded boxes (teeth), swept tubes (gums).

Dimension letters: N vertices, F triangles, S sections of a tube.
"""

from __future__ import annotations

import numpy as np


def uv_sphere(n_lat: int = 16, n_lon: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """Unit sphere with poles on +-Z: (N, 3) positions, (F, 3) outward-facing triangles.

    N = (n_lat - 1) * n_lon + 2: rings of latitude from the +Z pole to the -Z pole.
    """
    theta = np.linspace(0.0, np.pi, n_lat + 1)[1:-1]  # polar angle from +Z
    phi = np.linspace(0.0, 2 * np.pi, n_lon, endpoint=False)
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    ring = np.stack([st * np.cos(phi), st * np.sin(phi), ct * np.ones_like(phi)], -1)
    pos = np.concatenate([[[0, 0, 1.0]], ring.reshape(-1, 3), [[0, 0, -1.0]]])
    top, bottom = 0, len(pos) - 1
    idx = 1 + np.arange((n_lat - 1) * n_lon).reshape(n_lat - 1, n_lon)
    nxt = np.roll(idx, -1, axis=1)
    tris = [np.stack([np.full(n_lon, top), idx[0], nxt[0]], 1)]
    a, b, c, d = idx[:-1], nxt[:-1], idx[1:], nxt[1:]
    tris.append(np.stack([a, c, b], -1).reshape(-1, 3))
    tris.append(np.stack([b, c, d], -1).reshape(-1, 3))
    tris.append(np.stack([np.full(n_lon, bottom), nxt[-1], idx[-1]], 1))
    return pos, np.concatenate(tris).astype(np.int64)


def superellipsoid(half_extents: np.ndarray, exponent: float = 0.5, n_lat: int = 8,
                   n_lon: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """A rounded box: the unit sphere with each coordinate mapped to sign(x)|x|^exponent, then
    scaled by (3,) half extents. Returns (N, 3) positions and (F, 3) triangles."""
    pos, tris = uv_sphere(n_lat, n_lon)
    pos = np.sign(pos) * np.abs(pos) ** exponent
    return pos * np.asarray(half_extents, float), tris


def sweep_tube(centers: np.ndarray, frames: np.ndarray, half_axes: np.ndarray,
               n_ring: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """An elliptical tube along a polyline, with both ends capped.

    Args:
        centers: (S, 3) points along the curve.
        frames: (S, 2, 3) unit in-plane axes of each cross-section.
        half_axes: (S, 2) ellipse half-axes along those axes.
    Returns:
        (S * n_ring + 2, 3) positions and (F, 3) triangles.
    """
    ang = np.linspace(0, 2 * np.pi, n_ring, endpoint=False)
    cs = np.stack([np.cos(ang), np.sin(ang)], -1)  # (R, 2)
    ring = (centers[:, None, :] + (cs[None, :, 0, None] * half_axes[:, None, 0, None])
            * frames[:, None, 0] + (cs[None, :, 1, None] * half_axes[:, None, 1, None])
            * frames[:, None, 1])
    s = len(centers)
    pos = np.concatenate([ring.reshape(-1, 3), centers[:1], centers[-1:]])
    idx = np.arange(s * n_ring).reshape(s, n_ring)
    nxt = np.roll(idx, -1, axis=1)
    a, b, c, d = idx[:-1], nxt[:-1], idx[1:], nxt[1:]
    side = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3),
                           np.stack([b, d, c], -1).reshape(-1, 3)])
    cap0 = np.stack([np.full(n_ring, s * n_ring), nxt[0], idx[0]], 1)
    cap1 = np.stack([np.full(n_ring, s * n_ring + 1), idx[-1], nxt[-1]], 1)
    tris = np.concatenate([side, cap0, cap1]).astype(np.int64)
    return pos, _orient_outward(pos, tris)


def _orient_outward(pos: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Flip all triangles if the closed surface's signed volume is negative."""
    t = pos[tris]
    vol = np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum()
    return tris if vol >= 0 else tris[:, ::-1].copy()


def merge(parts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """One mesh from (positions (N_i, 3), triangles (F_i, 3)) pieces."""
    pos, tris, off = [], [], 0
    for p, t in parts:
        pos.append(p)
        tris.append(t + off)
        off += len(p)
    return np.concatenate(pos), np.concatenate(tris)
