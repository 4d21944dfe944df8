"""Small display GLBs for the viewer: one deformed primitive with a texture or vertex colors.

Dimension letters: N vertices, F triangles.

viser's plain mesh has one color; textured and heat-map display go through its GLB node, which
the server rebuilds on every update (normals included, so three.js shades smoothly).
"""

from __future__ import annotations

import io

import numpy as np

from toporig_cli.core.geometry import vertex_normals
from toporig_cli.export.gltf_document import glb_bytes

MAX_TEXTURE_PX = 1024
"""Display textures are downscaled to this size once, so each update resends little."""


def display_texture(data: bytes, max_px: int = MAX_TEXTURE_PX) -> tuple[bytes, str] | None:
    """Encoded image -> (JPEG or PNG bytes no larger than ``max_px``, mime); None if unreadable."""
    from PIL import Image, UnidentifiedImageError

    try:
        img = Image.open(io.BytesIO(data))
        img.load()
    except (UnidentifiedImageError, OSError, ValueError):
        return None
    img.thumbnail((max_px, max_px))
    buf = io.BytesIO()
    if img.mode in ("RGBA", "LA", "P"):
        img.convert("RGBA").save(buf, format="PNG")
        return buf.getvalue(), "image/png"
    img.convert("RGB").save(buf, format="JPEG", quality=90)
    return buf.getvalue(), "image/jpeg"


def heat_colors(values: np.ndarray, vmax: float) -> np.ndarray:
    """(N,) displacement -> (N, 3) uint8 colors: dark blue (0) -> cyan -> yellow -> red (vmax)."""
    t = np.clip(np.asarray(values, np.float64) / max(vmax, 1e-12), 0.0, 1.0)
    stops = np.array([[0.13, 0.15, 0.45], [0.1, 0.7, 0.85], [0.95, 0.9, 0.2], [0.85, 0.1, 0.1]])
    x = t * (len(stops) - 1)
    i = np.minimum(x.astype(np.int64), len(stops) - 2)
    f = (x - i)[:, None]
    return np.round(255 * ((1 - f) * stops[i] + f * stops[i + 1])).astype(np.uint8)


def mesh_glb(positions: np.ndarray, triangles: np.ndarray, *, uv: np.ndarray | None = None,
             texture: tuple[bytes, str] | None = None, colors: np.ndarray | None = None,
             base_color: tuple[float, float, float, float] = (0.8, 0.8, 0.8, 1.0)) -> bytes:
    """A one-mesh GLB.

    Args:
        positions: (N, 3) float positions.
        triangles: (F, 3) int indices.
        uv: (N, 2) float texture coordinates (with ``texture``).
        texture: (encoded image, mime) base-color texture.
        colors: (N, 3) uint8 vertex colors (COLOR_0, normalized).
        base_color: RGBA factor.
    """
    pos = np.ascontiguousarray(positions, np.float32)
    tri = np.ascontiguousarray(triangles, np.uint32)
    nrm = vertex_normals(pos, tri.astype(np.int64)).astype(np.float32)
    chunks: list[bytes] = []
    views: list[dict] = []
    accessors: list[dict] = []
    size = 0

    def add(data: bytes, target: int | None = None) -> int:
        nonlocal size
        pad = (-size) % 4
        chunks.append(b"\x00" * pad)
        size += pad
        view = {"buffer": 0, "byteOffset": size, "byteLength": len(data)}
        if target:
            view["target"] = target
        chunks.append(data)
        size += len(data)
        views.append(view)
        return len(views) - 1

    def acc(arr: np.ndarray, kind: str, ctype: int, target: int | None, **extra: object) -> int:
        accessors.append({"bufferView": add(arr.tobytes(), target), "componentType": ctype,
                          "count": int(len(arr)), "type": kind, **extra})
        return len(accessors) - 1

    lo, hi = pos.min(0), pos.max(0)
    attrs = {"POSITION": acc(pos, "VEC3", 5126, 34962, min=lo.tolist(), max=hi.tolist()),
             "NORMAL": acc(nrm, "VEC3", 5126, 34962)}
    material: dict = {"pbrMetallicRoughness": {"baseColorFactor": list(base_color),
                                               "metallicFactor": 0.0, "roughnessFactor": 0.75},
                      "doubleSided": True}
    doc: dict = {"asset": {"version": "2.0", "generator": "toporig view"}}
    if colors is not None:
        rgba = np.c_[colors, np.full(len(colors), 255, np.uint8)].astype(np.uint8)
        attrs["COLOR_0"] = acc(rgba, "VEC4", 5121, 34962, normalized=True)
        material["pbrMetallicRoughness"]["baseColorFactor"] = [1.0, 1.0, 1.0, 1.0]
    elif texture is not None and uv is not None:
        attrs["TEXCOORD_0"] = acc(np.ascontiguousarray(uv, np.float32), "VEC2", 5126, 34962)
        doc["images"] = [{"bufferView": add(texture[0]), "mimeType": texture[1]}]
        doc["textures"] = [{"source": 0}]
        material["pbrMetallicRoughness"]["baseColorTexture"] = {"index": 0}
        material["pbrMetallicRoughness"]["baseColorFactor"] = [1.0, 1.0, 1.0, base_color[3]]
    idx = acc(tri.reshape(-1), "SCALAR", 5125, 34963)
    doc.update({"scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
                "meshes": [{"primitives": [{"attributes": attrs, "indices": idx,
                                            "material": 0}]}],
                "materials": [material], "accessors": accessors, "bufferViews": views})
    blob = b"".join(chunks)
    doc["buffers"] = [{"byteLength": len(blob)}]
    return glb_bytes(doc, blob)
