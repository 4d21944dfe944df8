"""glTF binary data: buffers (GLB chunk, data: URIs, files beside the input), images and
accessors (strides, sparse substitution, normalized integers dequantized per the spec).

Every offset and length is bounds-checked; a uri leaving the input's folder is an InputError.
"""

from __future__ import annotations

import base64
import binascii
import re
from pathlib import Path
from urllib.parse import unquote_to_bytes

import numpy as np

from toporig_cli.errors import InputError, MeshFormatError, UnsupportedFeature
from toporig_cli.io import read_file_limited, resolve_inside
from toporig_cli.io.gltf_checks import TYPE_SIZES

COMPONENT_DTYPES = {5120: "i1", 5121: "u1", 5122: "i2", 5123: "u2", 5125: "u4", 5126: "f4"}
_DATA_URI = re.compile(r"^data:([^,]*?)(;base64)?,(.*)$", re.S)


def decode_data_uri(uri: str, path: Path, what: str) -> tuple[bytes, str]:
    """``data:`` URI -> (bytes, mime type); MeshFormatError when it does not decode."""
    m = _DATA_URI.match(uri)
    if not m:
        raise MeshFormatError(f"{path}: {what} has a malformed data: URI")
    mime, is_b64, payload = m.group(1) or "", m.group(2), m.group(3)
    if is_b64:
        try:
            return base64.b64decode(payload, validate=True), mime
        except (binascii.Error, ValueError) as exc:
            raise MeshFormatError(f"{path}: {what} has an undecodable base64 data: URI "
                                  f"({exc})") from None
    return unquote_to_bytes(payload), mime


def _resource(uri: str, path: Path, max_bytes: int, what: str) -> tuple[bytes, str]:
    if uri.startswith("data:"):
        return decode_data_uri(uri, path, what)
    if re.match(r"^[A-Za-z][A-Za-z0-9+.-]*://", uri):
        raise UnsupportedFeature(f"{path}: {what} uri {uri!r} is remote; only local files and "
                                 "data: URIs are read")
    target = resolve_inside(path.parent, uri, path, f"{what} uri")
    if target.exists() and not target.is_file():
        raise InputError(f"{path}: {what} uri {uri!r} names a folder, not a file")
    if not target.is_file():
        raise InputError(f"{path}: {what} file {uri!r} not found next to the glTF")
    return read_file_limited(target, max_bytes, what), ""


def load_buffers(doc: dict, binary: bytes | None, path: Path, max_bytes: int) -> list[bytes]:
    """The bytes of every buffer, each checked against its declared byteLength."""
    out: list[bytes] = []
    for i, buf in enumerate(doc.get("buffers", []) or []):
        uri = buf.get("uri")
        if uri is None:
            if i != 0 or binary is None:
                raise MeshFormatError(f"{path}: buffer {i} has no uri and no GLB BIN chunk")
            data = binary
        else:
            data = _resource(uri, path, max_bytes, f"buffer {i}")[0]
        need = int(buf.get("byteLength", 0))
        if len(data) < need:
            raise MeshFormatError(f"{path}: truncated buffer {i} ({len(data)} bytes, "
                                  f"byteLength says {need})")
        out.append(data)
    return out


def load_images(doc: dict, buffers: list[bytes], path: Path,
                max_bytes: int) -> list[tuple[bytes | None, str]]:
    """(bytes, mime) of every image ((None, mime) for one with neither uri nor bufferView).
    A missing external file is an InputError: the writer embeds images, it cannot keep a uri
    that points at nothing."""
    out: list[tuple[bytes | None, str]] = []
    for i, img in enumerate(doc.get("images", []) or []):
        mime = img.get("mimeType", "")
        if "bufferView" in img:
            out.append((buffer_view_bytes(doc, buffers, img["bufferView"], path), mime))
        elif "uri" in img:
            try:
                data, uri_mime = _resource(img["uri"], path, max_bytes, f"image {i}")
            except InputError as exc:
                if "not found" in str(exc):  # the output would point at nothing
                    raise InputError(f"{exc}; the output embeds every image, so it must be "
                                     "there") from None
                raise
            out.append((data, mime or uri_mime or sniff_mime(data)))
        else:
            out.append((None, mime))
    return out


def sniff_mime(data: bytes) -> str:
    """Image MIME type from magic bytes (PNG, JPEG, WebP, KTX2); "" when unknown."""
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return "image/png"
    if data[:3] == b"\xff\xd8\xff":
        return "image/jpeg"
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "image/webp"
    if data[:12] == b"\xabKTX 20\xbb\r\n\x1a\n":
        return "image/ktx2"
    return ""


def buffer_view_bytes(doc: dict, buffers: list[bytes], index: int, path: Path) -> bytes:
    """The bytes one bufferView spans, bounds-checked."""
    views = doc.get("bufferViews", []) or []
    if not 0 <= index < len(views):
        raise MeshFormatError(f"{path}: bufferView {index} does not exist")
    view = views[index]
    b = view.get("buffer", -1)
    if not 0 <= b < len(buffers):
        raise MeshFormatError(f"{path}: bufferView {index} uses missing buffer {b}")
    start, length = int(view.get("byteOffset", 0)), int(view.get("byteLength", 0))
    if start + length > len(buffers[b]):
        raise MeshFormatError(f"{path}: truncated data (bufferView {index} ends at byte "
                              f"{start + length}, buffer {b} has {len(buffers[b])})")
    return buffers[b][start:start + length]


def _strided(doc: dict, buffers: list[bytes], view_index: int, offset: int, count: int,
             ncomp: int, dtype: np.dtype, path: Path, what: str) -> np.ndarray:
    views = doc.get("bufferViews", []) or []
    if not isinstance(view_index, int) or not 0 <= view_index < len(views):
        raise MeshFormatError(f"{path}: {what} uses missing bufferView {view_index}")
    view = views[view_index]
    data = buffer_view_bytes(doc, buffers, view_index, path)
    elem = ncomp * dtype.itemsize
    stride = int(view.get("byteStride", 0)) or elem
    if count == 0:
        return np.zeros((0, ncomp), dtype)
    end = offset + stride * (count - 1) + elem
    if end > len(data):
        raise MeshFormatError(f"{path}: truncated data ({what} needs {end} bytes of bufferView "
                              f"{view_index}, which has {len(data)})")
    arr = np.ndarray((count, ncomp), dtype, buffer=data, offset=offset,
                     strides=(stride, dtype.itemsize))
    return np.array(arr)


def dequantize(values: np.ndarray, component_type: int) -> np.ndarray:
    """Normalized integer components -> float64 per the glTF spec (e.g. int8: max(c/127, -1))."""
    scale = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0, 5125: 4294967295.0}
    if component_type == 5126:
        return values.astype(np.float64)
    out = values.astype(np.float64) / scale[component_type]
    return np.maximum(out, -1.0) if component_type in (5120, 5122) else out


def read_accessor(doc: dict, buffers: list[bytes], index: int, path: Path) -> np.ndarray:
    """Accessor -> (count, components) array: float64 for float/normalized data, else ints.

    Handles byte strides, sparse substitution and accessors without a bufferView.
    """
    accessors = doc.get("accessors", []) or []
    if not isinstance(index, int) or not 0 <= index < len(accessors):
        raise MeshFormatError(f"{path}: accessor {index} does not exist")
    acc = accessors[index]
    what = f"accessor {index}"
    try:
        ctype = int(acc["componentType"])
        dtype = np.dtype("<" + COMPONENT_DTYPES[ctype])
        ncomp = TYPE_SIZES[acc["type"]]
        count = int(acc["count"])
    except (KeyError, TypeError, ValueError):
        raise MeshFormatError(f"{path}: {what} has a bad componentType/type/count") from None
    if "bufferView" in acc:
        values = _strided(doc, buffers, acc["bufferView"], int(acc.get("byteOffset", 0)), count,
                          ncomp, dtype, path, what)
    else:
        values = np.zeros((count, ncomp), dtype)
    sparse = acc.get("sparse")
    if sparse:
        n = int(sparse.get("count", 0))
        ind, val = sparse.get("indices", {}), sparse.get("values", {})
        itype = np.dtype("<" + COMPONENT_DTYPES.get(int(ind.get("componentType", 5125)), "u4"))
        idx = _strided(doc, buffers, ind.get("bufferView", -1), int(ind.get("byteOffset", 0)), n,
                       1, itype, path, f"{what} sparse indices")[:, 0].astype(np.int64)
        sub = _strided(doc, buffers, val.get("bufferView", -1), int(val.get("byteOffset", 0)), n,
                       ncomp, dtype, path, f"{what} sparse values")
        if n and (idx.min() < 0 or idx.max() >= count):
            raise MeshFormatError(f"{path}: {what} sparse index out of range")
        if n > 1 and (np.diff(idx) <= 0).any():
            raise MeshFormatError(f"{path}: {what} sparse indices are not strictly increasing")
        values = values.copy()
        values[idx] = sub
    if acc.get("normalized") or ctype == 5126:
        return dequantize(values, ctype)
    return values.astype(np.int64) if dtype.kind in "iu" else values
