"""Read written GLBs back with pygltflib alone (independent of toporig's reader)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pygltflib

_DT = {5120: "<i1", 5121: "<u1", 5122: "<i2", 5123: "<u2", 5125: "<u4", 5126: "<f4"}
_N = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


def load(path: Path) -> pygltflib.GLTF2:
    return pygltflib.GLTF2().load(str(path))


def _view(g: pygltflib.GLTF2, view: int, offset: int, count: int, n: int, dt: str) -> np.ndarray:
    bv = g.bufferViews[view]
    blob = g.binary_blob()
    item = np.dtype(dt).itemsize
    stride = bv.byteStride or n * item
    start = (bv.byteOffset or 0) + offset
    arr = np.ndarray((count, n), dt, buffer=blob, offset=start, strides=(stride, item))
    return np.array(arr)


def accessor(g: pygltflib.GLTF2, index: int) -> np.ndarray:
    """(count, n) array of an accessor, sparse applied, no dequantization."""
    a = g.accessors[index]
    n, dt = _N[a.type], _DT[a.componentType]
    if a.bufferView is not None:
        out = _view(g, a.bufferView, a.byteOffset or 0, a.count, n, dt)
    else:
        out = np.zeros((a.count, n), dt)
    if a.sparse is not None:
        idx = _view(g, a.sparse.indices.bufferView, a.sparse.indices.byteOffset or 0,
                    a.sparse.count, 1, _DT[a.sparse.indices.componentType])[:, 0]
        out[idx.astype(np.int64)] = _view(g, a.sparse.values.bufferView,
                                          a.sparse.values.byteOffset or 0, a.sparse.count, n, dt)
    return out


def primitive(g: pygltflib.GLTF2, mesh: int, prim: int) -> dict[str, np.ndarray]:
    """POSITION/TEXCOORD_0/NORMAL/indices and targets (list of dicts) of one primitive."""
    p = g.meshes[mesh].primitives[prim]
    out: dict = {}
    for key in ("POSITION", "NORMAL", "TEXCOORD_0"):
        idx = getattr(p.attributes, key)
        if idx is not None:
            out[key] = accessor(g, idx)
    out["indices"] = accessor(g, p.indices)[:, 0].reshape(-1, 3)
    out["targets"] = [{k: accessor(g, v) for k, v in (t.items() if isinstance(t, dict)
                                                       else vars(t).items()) if v is not None}
                      for t in (p.targets or [])]
    return out


def raw_json(path: Path) -> dict:
    """The GLB's JSON chunk exactly as written (pygltflib's to_json adds defaults)."""
    import json
    import struct

    data = Path(path).read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    return json.loads(data[20:20 + n])
