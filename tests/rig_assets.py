"""A code-built rigged head for the viewer/animate tests: a UV sphere (Y-up, face toward +Z)
with the 53 ICT targets written by ``export.gltf.write_gltf``; a few targets move (jawOpen
drops the lower front, smiles pull the mouth corners, blinks and brows move the upper front),
the rest are zero. Optionally textured (a PNG with a colour gradient and a grid)."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from toporig_cli.controls import ICT_NAMES
from toporig_cli.core.asset import Asset, Material, Primitive
from toporig_cli.export.gltf import write_gltf


def uv_sphere(n_lat: int, n_lon: int, radius: float = 10.0) -> tuple[np.ndarray, np.ndarray,
                                                                        np.ndarray]:
    """(N, 3) positions, (F, 3) triangles, (N, 2) uv of a sphere with a UV seam (poles split)."""
    lat = np.linspace(0, np.pi, n_lat + 1)
    lon = np.linspace(0, 2 * np.pi, n_lon + 1)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    pos = np.c_[radius * np.sin(la.ravel()) * np.sin(lo.ravel()), radius * np.cos(la.ravel()),
                radius * np.sin(la.ravel()) * np.cos(lo.ravel())]
    uv = np.c_[lo.ravel() / (2 * np.pi), la.ravel() / np.pi]
    i, j = np.meshgrid(np.arange(n_lat), np.arange(n_lon), indexing="ij")
    a = (i * (n_lon + 1) + j).ravel()
    b, c, d = a + n_lon + 1, a + n_lon + 2, a + 1
    tri = np.concatenate([np.c_[a, b, c], np.c_[a, c, d]])
    return pos, tri.astype(np.int64), uv


def head_targets(pos: np.ndarray) -> np.ndarray:
    """(53, N, 3) deltas in ICT order for sphere positions (N, 3)."""
    r = np.linalg.norm(pos, axis=1).max()
    x, y, z = (pos / r).T
    front = np.clip(z, 0, 1)
    d = np.zeros((len(ICT_NAMES), len(pos), 3))
    idx = {n: i for i, n in enumerate(ICT_NAMES)}
    jaw = front * np.clip(-y - 0.15, 0, 1) * 2.0  # lower front
    d[idx["jawOpen"], :, 1] = -0.6 * r * jaw
    d[idx["jawOpen"], :, 2] = 0.15 * r * jaw
    for name, sx in (("mouthSmile_L", 1), ("mouthSmile_R", -1)):
        w = front * np.exp(-((x - 0.35 * sx) ** 2 + (y + 0.35) ** 2) / 0.02)
        d[idx[name], :, 0] = 0.1 * r * sx * w
        d[idx[name], :, 1] = 0.1 * r * w
    for name, sx in (("eyeBlink_L", 1), ("eyeBlink_R", -1)):
        w = front * np.exp(-((x - 0.35 * sx) ** 2 + (y - 0.3) ** 2) / 0.01)
        d[idx[name], :, 1] = -0.08 * r * w
    for name, sx in (("browInnerUp_L", 1), ("browInnerUp_R", -1)):
        w = front * np.exp(-((x - 0.15 * sx) ** 2 + (y - 0.55) ** 2) / 0.02)
        d[idx[name], :, 1] = 0.08 * r * w
    return d


def texture_png(size: int = 256) -> bytes:
    from PIL import Image

    u, v = np.meshgrid(np.linspace(0, 1, size), np.linspace(0, 1, size))
    grid = ((np.floor(u * 16) + np.floor(v * 16)) % 2) * 30
    img = np.stack([200 + 55 * u - grid, 150 + 60 * v - grid, 120 + 0 * u - grid], -1)
    buf = io.BytesIO()
    Image.fromarray(np.clip(img, 0, 255).astype(np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


def make_rigged_head(path: Path, n_lat: int = 48, n_lon: int = 64, textured: bool = True,
                     names: tuple[str, ...] = ICT_NAMES) -> Path:
    """Write the rigged sphere head to ``path`` (.glb); returns it."""
    pos, tri, uv = uv_sphere(n_lat, n_lon)
    mat = Material(name="skin", base_color=(0.9, 0.75, 0.65, 1.0),
                   texture=texture_png() if textured else None,
                   texture_mime="image/png" if textured else None)
    prim = Primitive(positions=pos, triangles=tri, uv=uv, material=0, name="head")
    asset = Asset(path=path.with_suffix(".src.obj"), format="obj", primitives=[prim],
                  materials=[mat])
    write_gltf(asset, [head_targets(pos)], list(names), path)
    return path
