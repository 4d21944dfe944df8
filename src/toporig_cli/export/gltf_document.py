"""The pieces of a glTF document the writers share: one growing binary buffer with its
bufferViews and accessors (dense, sparse or data-free morph deltas), the GLB container, and the
input's own document with all its buffers merged into one and its images embedded.

Used by ``export.gltf`` (rigged files) and ``animate.anim`` (animated ones).
"""

from __future__ import annotations

import copy
import json
import logging
import struct
from typing import Any

import numpy as np

from toporig_cli.core.asset import Asset
from toporig_cli.io.gltf import sniff_mime

log = logging.getLogger(__name__)

ARRAY_BUFFER = 34962
ELEMENT_ARRAY_BUFFER = 34963
FLOAT = 5126
class BufferBuilder:
    """One growing binary buffer plus the bufferViews/accessors that point into it."""

    def __init__(self, doc: dict, sparse: bool = True) -> None:
        self.doc = doc
        self.sparse = sparse
        self.chunks: list[bytes] = []
        self.size = 0
        doc.setdefault("bufferViews", [])
        doc.setdefault("accessors", [])

    def append(self, data: bytes, align: int = 4) -> int:
        pad = (-self.size) % align
        if pad:
            self.chunks.append(b"\x00" * pad)
            self.size += pad
        offset = self.size
        self.chunks.append(data)
        self.size += len(data)
        return offset

    def view(self, data: bytes, target: int | None = None, align: int = 4) -> int:
        view: dict[str, Any] = {"buffer": 0, "byteOffset": self.append(data, align),
                                "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        self.doc["bufferViews"].append(view)
        return len(self.doc["bufferViews"]) - 1

    def accessor(self, values: np.ndarray, kind: str, target: int | None = ARRAY_BUFFER,
                 minmax: bool = False) -> int:
        """Dense accessor of (N, C) float32 or (N,) uint data."""
        arr = np.ascontiguousarray(values)
        ctype = {np.dtype("float32"): FLOAT, np.dtype("uint16"): 5123,
                 np.dtype("uint32"): 5125}[arr.dtype]
        acc: dict[str, Any] = {"bufferView": self.view(arr.astype(arr.dtype.newbyteorder("<"))
                                                       .tobytes(), target),
                               "componentType": ctype, "count": int(len(arr)), "type": kind}
        if minmax:
            flat = arr.reshape(len(arr), -1)
            acc["min"] = [json_number(x) for x in flat.min(0)] if len(arr) else [0] * flat.shape[1]
            acc["max"] = [json_number(x) for x in flat.max(0)] if len(arr) else [0] * flat.shape[1]
        self.doc["accessors"].append(acc)
        return len(self.doc["accessors"]) - 1

    def delta_accessor(self, delta: np.ndarray) -> int:
        """(N, 3) float32 morph delta: sparse, zero (no data) or dense, whichever is smallest."""
        d = np.ascontiguousarray(delta, np.float32)
        n = len(d)
        rows = np.flatnonzero((d != 0).any(axis=1))
        acc: dict[str, Any] = {"componentType": FLOAT, "count": n, "type": "VEC3"}
        lo = hi = np.zeros(3, np.float32)
        if len(rows) == n:
            lo, hi = d.min(0), d.max(0)
        elif len(rows):  # the bounds of the moving rows and of the zeros
            moving = d[rows]
            lo, hi = np.minimum(moving.min(0), 0.0), np.maximum(moving.max(0), 0.0)
        acc["min"], acc["max"] = [json_number(x) for x in lo], [json_number(x) for x in hi]
        isize = 2 if n <= 65536 else 4
        if not self.sparse:
            acc["bufferView"] = self.view(d.astype("<f4").tobytes(), ARRAY_BUFFER)
        elif len(rows) == 0:
            pass  # no bufferView and no sparse: the accessor is all zeros
        elif len(rows) * (12 + isize) < n * 12:
            itype = np.uint16 if isize == 2 else np.uint32
            acc["sparse"] = {
                "count": int(len(rows)),
                "indices": {"bufferView": self.view(rows.astype(itype).astype(
                    np.dtype(itype).newbyteorder("<")).tobytes()),
                    "componentType": 5123 if isize == 2 else 5125},
                "values": {"bufferView": self.view(d[rows].astype("<f4").tobytes())},
            }
        else:
            acc["bufferView"] = self.view(d.astype("<f4").tobytes(), ARRAY_BUFFER)
        self.doc["accessors"].append(acc)
        return len(self.doc["accessors"]) - 1

    def blob(self) -> bytes:
        return b"".join(self.chunks)


def json_number(x: Any) -> float | int:
    """A float32/int scalar as an exact JSON number."""
    v = float(x)
    return int(v) if v.is_integer() and abs(v) < 2**53 else v


def glb_bytes(doc: dict, blob: bytes) -> bytes:
    """The GLB container: 12-byte header, space-padded JSON chunk, zero-padded BIN chunk."""
    js = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    js += b" " * ((-len(js)) % 4)
    parts = [struct.pack("<II", len(js), 0x4E4F534A), js]
    if blob:
        blob = blob + b"\x00" * ((-len(blob)) % 4)
        parts += [struct.pack("<II", len(blob), 0x004E4942), blob]
    body = b"".join(parts)
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


def prune_empty(doc: dict) -> None:
    """Drop the document's empty top-level arrays (the validator warns on them)."""
    for key in ("bufferViews", "accessors", "images", "textures", "samplers", "materials",
                "buffers"):
        if key in doc and not doc[key]:
            del doc[key]


def input_document(asset: Asset, sparse: bool = True) -> tuple[dict, BufferBuilder]:
    """Copy the input JSON; merge all its buffers into one and embed every image."""
    doc = copy.deepcopy(asset.meta["gltf_json"])
    buffers: list[bytes] = asset.meta.get("gltf_buffers", [])
    builder = BufferBuilder(doc, sparse)
    base = []
    for i, data in enumerate(buffers):
        length = int(doc["buffers"][i].get("byteLength", len(data)))
        base.append(builder.append(data[:length], align=16))
    for view in doc.get("bufferViews", []):
        view["byteOffset"] = int(view.get("byteOffset", 0)) + base[view["buffer"]]
        view["buffer"] = 0
    for i, (data, mime) in enumerate(asset.meta.get("gltf_images", [])):
        img = doc["images"][i]
        if "uri" in img and data is not None:
            mime = mime or sniff_mime(data) or img.get("mimeType", "")
            if not mime:
                log.warning("image %d has an unknown type; keeping its uri", i)
                continue
            del img["uri"]
            img["bufferView"] = builder.view(data)
            img["mimeType"] = mime
    return doc, builder
