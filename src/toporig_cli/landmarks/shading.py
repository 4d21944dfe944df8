"""Shading of ray-cast hits: base colour (texture, vertex colours or a flat skin tone) times a
lighting style; and the colour ramp of error maps (``render_heatmap_colors``).

One ray cast can be shaded several ways (the hits are kept in ``RenderResult``), so the face
search tries more looks of the same view for the price of one detector call each:

- ``headlight``: ambient + Lambert from a light at the camera (flat, but never dark);
- ``key``: a key light from above and in front, with a weak headlight fill: brows, nose and
  lips cast shading below them, as in a photograph;
- ``cavity``: the headlight darkened where the surface is concave (eye sockets, the lip line,
  nostrils, creases) and on a skin tint when the mesh has no colours of its own: sculpted
  heads with no eyeballs, no texture and flat grey materials read as faces.

Dimension letters: V vertices, F triangles, N hit pixels.
"""

from __future__ import annotations

import numpy as np

STYLES = ("headlight", "key", "cavity")
KEY_LIGHT = np.array([0.0, -0.75, -0.66])
"""Direction toward the key light in camera axes (x right, y down, z view): up and toward
the camera."""
CAVITY_GAIN = 2.5
"""Darkening per unit of scale-free concavity (``concavity``)."""


def unit_colors(colors: np.ndarray) -> np.ndarray:
    """uint8 or float colours -> float64 in [0, 1]."""
    c = np.asarray(colors)
    return c.astype(np.float64) / 255.0 if c.dtype.kind in "ui" else c.astype(np.float64)


def sample_texture(texture: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear, wrapping lookup of ``texture`` (Ht, Wt, C) at ``uv`` (N, 2) (v up) -> (N, 3)
    float64 in [0, 1]."""
    tex = unit_colors(texture)
    if tex.ndim == 2:
        tex = tex[:, :, None]
    if tex.shape[2] == 1:
        tex = np.repeat(tex, 3, axis=2)
    th, tw = tex.shape[:2]
    x = (uv[:, 0] % 1.0) * tw - 0.5
    y = ((1.0 - uv[:, 1]) % 1.0) * th - 0.5
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    x0, x1 = x0 % tw, (x0 + 1) % tw
    y0, y1 = y0 % th, (y0 + 1) % th
    top = tex[y0, x0, :3] * (1 - fx) + tex[y0, x1, :3] * fx
    bot = tex[y1, x0, :3] * (1 - fx) + tex[y1, x1, :3] * fx
    return top * (1 - fy) + bot * fy


def base_colors(faces: np.ndarray, face: np.ndarray, bary: np.ndarray, base_color: np.ndarray,
                vertex_colors: np.ndarray | None = None, uv: np.ndarray | None = None,
                texture: np.ndarray | None = None) -> np.ndarray:
    """(N, 3) base colour of hits on triangles ``face`` (N,) at barycentrics ``bary`` (N, 3):
    texture where ``uv`` (V, 2) or (F, 3, 2) is finite, else vertex colours, else
    ``base_color``."""
    fidx = faces[face]
    if vertex_colors is not None:
        color = np.einsum("nk,nkc->nc", bary, unit_colors(vertex_colors)[:, :3][fidx])
    else:
        color = np.broadcast_to(np.asarray(base_color, np.float64), (len(face), 3)).copy()
    if texture is not None and uv is not None:
        uv = np.asarray(uv, np.float64)
        corner_uv = uv[face] if uv.ndim == 3 else uv[fidx]  # (N, 3, 2)
        tuv = np.einsum("nk,nkc->nc", bary, corner_uv)
        textured = np.isfinite(tuv).all(1)
        color[textured] = sample_texture(texture, tuv[textured])
    return color


def concavity(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(V,) scale-free concavity: the uniform Laplacian (mean of the neighbours minus the
    vertex) along the vertex normal, over the mean neighbour distance; > 0 in a hollow."""
    n = len(vertices)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.concatenate([e, e[:, ::-1]])
    deg = np.bincount(e[:, 0], minlength=n).astype(np.float64)
    nbr = np.stack([np.bincount(e[:, 0], vertices[e[:, 1], c], n) for c in range(3)], 1)
    lap = nbr / np.maximum(deg, 1)[:, None] - vertices
    dist = np.bincount(e[:, 0], np.linalg.norm(vertices[e[:, 1]] - vertices[e[:, 0]], axis=1), n)
    dist /= np.maximum(deg, 1)
    return np.einsum("nc,nc->n", lap, normals) / np.maximum(dist, 1e-12)


def light(style: str, normals: np.ndarray, dirs: np.ndarray, camera_rotation: np.ndarray,
          hollow: np.ndarray | None = None) -> np.ndarray:
    """(N,) light intensity in [0, 1] of hits with unit ``normals`` (N, 3) facing the camera,
    seen along ``dirs`` (N, 3); ``hollow`` (N,) is the interpolated ``concavity`` (cavity)."""
    lambert = np.clip(-np.einsum("nc,nc->n", normals, dirs), 0.0, 1.0)
    if style == "headlight":
        return 0.25 + 0.75 * lambert
    if style == "key":
        key = KEY_LIGHT @ camera_rotation  # camera axes -> world
        key /= np.linalg.norm(key)
        return np.clip(0.12 + 0.28 * lambert + 0.75 * np.clip(normals @ key, 0.0, 1.0), 0, 1)
    if style == "cavity":
        dark = np.clip(CAVITY_GAIN * np.clip(hollow, 0.0, None), 0.0, 0.8)
        return (0.2 + 0.8 * lambert) * (1.0 - dark)
    raise ValueError(f"unknown shading style {style!r}; known: {', '.join(STYLES)}")


_HEAT_STOPS = np.array([[0.05, 0.03, 0.53], [0.0, 0.45, 0.95], [0.1, 0.8, 0.55],
                        [0.95, 0.85, 0.1], [0.85, 0.1, 0.1]])


def render_heatmap_colors(values: np.ndarray, vmax: float | None = None,
                          vmin: float = 0.0) -> np.ndarray:
    """Map scalars (N,) to (N, 3) uint8 colours, dark blue (vmin) -> red (vmax); NaN -> grey.
    ``vmax`` defaults to the largest finite value."""
    v = np.asarray(values, np.float64)
    finite = np.isfinite(v)
    if vmax is None:
        vmax = float(v[finite].max()) if finite.any() else 1.0
    t = np.clip((v - vmin) / max(vmax - vmin, 1e-12), 0.0, 1.0)
    t = np.where(finite, t, 0.0) * (len(_HEAT_STOPS) - 1)
    i = np.minimum(np.floor(t).astype(np.int64), len(_HEAT_STOPS) - 2)
    f = (t - i)[:, None]
    rgb = _HEAT_STOPS[i] * (1 - f) + _HEAT_STOPS[i + 1] * f
    rgb[~finite] = 0.5
    return np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint8)
