"""glTF 2.0 / GLB reader.

The JSON is parsed into ``pygltflib.GLTF2`` (``Asset.document``); the exact input JSON
(``Asset.meta["gltf_json"]``), the bytes of every buffer (``meta["gltf_buffers"]``) and of
every image (``meta["gltf_images"]``) are kept too, so the writer can return the input document
with only morph targets added.

Conventions and limits:
- One :class:`Primitive` per glTF mesh primitive of every mesh that a node of the default scene
  (or of all root nodes, without scenes) instances; vertices in accessor order.
- ``Primitive.world`` is the world matrix of the *first* node (depth-first scene order) that
  instances the mesh. A mesh instanced by several nodes gets its targets in that node's frame;
  the other instances show the same local deltas through their own transforms.
- Skinned meshes: the rest pose ``world(joint 0) @ inverseBindMatrix 0`` is used as ``world``
  (exact when the file is exported in its bind pose, as DCC tools do).
- Accessors: every component type, ``normalized`` ints dequantized per the spec (so
  ``KHR_mesh_quantization`` works), byte strides, sparse accessors, accessors without a
  bufferView (zeros). Triangle strips and fans are converted to triangles for the welded view;
  points and lines are refused (UnsupportedFeature), as are Draco/meshopt compression.
- Buffers and images: GLB BIN chunk, ``data:`` URIs (bad ones -> MeshFormatError), files
  relative to the input's folder (a uri leaving the folder -> InputError).
"""

from __future__ import annotations

import base64
import binascii
import json
import logging
import re
import struct
from pathlib import Path
from typing import Any
from urllib.parse import unquote_to_bytes

import numpy as np

from toporig_cli.core.asset import Asset, Material, Primitive
from toporig_cli.errors import InputError, MeshFormatError, UnsupportedFeature
from toporig_cli.io import read_file_limited, resolve_inside

log = logging.getLogger(__name__)

GLB_MAGIC = b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942
COMPONENT_DTYPES = {5120: "i1", 5121: "u1", 5122: "i2", 5123: "u2", 5125: "u4", 5126: "f4"}
TYPE_SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
UNSUPPORTED_EXTENSIONS = {"KHR_draco_mesh_compression": "Draco mesh compression",
                          "EXT_meshopt_compression": "meshopt compression"}
_DATA_URI = re.compile(r"^data:([^,]*?)(;base64)?,(.*)$", re.S)


def split_glb(data: bytes, path: Path) -> tuple[bytes, bytes | None]:
    """GLB container -> (JSON chunk bytes, BIN chunk bytes or None), checking every length."""
    if len(data) < 12:
        raise MeshFormatError(f"{path}: truncated GLB ({len(data)} bytes, header needs 12)")
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    if magic != GLB_MAGIC:
        raise MeshFormatError(f"{path}: not a GLB file (magic {magic!r}, expected b'glTF')")
    if version != 2:
        raise UnsupportedFeature(f"{path}: GLB version {version}; only glTF 2.0 is supported")
    if length > len(data):
        raise MeshFormatError(f"{path}: truncated GLB (header says {length} bytes, file has "
                              f"{len(data)})")
    chunks: list[tuple[int, bytes]] = []
    offset = 12
    while offset < length:
        if offset + 8 > length:
            raise MeshFormatError(f"{path}: truncated GLB chunk header at byte {offset}")
        clen, ctype = struct.unpack_from("<II", data, offset)
        if offset + 8 + clen > length:
            raise MeshFormatError(f"{path}: truncated GLB (chunk at byte {offset} needs {clen} "
                                  f"bytes, {length - offset - 8} left)")
        chunks.append((ctype, data[offset + 8:offset + 8 + clen]))
        offset += 8 + clen
    if not chunks or chunks[0][0] != CHUNK_JSON:
        raise MeshFormatError(f"{path}: GLB does not start with a JSON chunk")
    binary = chunks[1][1] if len(chunks) > 1 and chunks[1][0] == CHUNK_BIN else None
    return chunks[0][1], binary


def parse_json(raw: bytes, path: Path) -> dict[str, Any]:
    """glTF JSON bytes -> dict, with a one-line error for anything malformed."""
    try:
        doc = json.loads(raw.decode("utf-8-sig"))
    except UnicodeDecodeError:
        raise MeshFormatError(f"{path}: glTF JSON is not UTF-8") from None
    except json.JSONDecodeError as exc:
        raise MeshFormatError(f"{path}: corrupt glTF JSON (line {exc.lineno}, column "
                              f"{exc.colno}: {exc.msg})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("asset"), dict):
        raise MeshFormatError(f"{path}: not a glTF document (no 'asset' object)")
    version = str(doc["asset"].get("version", ""))
    if not version.startswith("2."):
        raise UnsupportedFeature(f"{path}: glTF version {version or '(missing)'}; only 2.0 "
                                 "is supported")
    for ext in doc.get("extensionsRequired", []) or []:
        if ext in UNSUPPORTED_EXTENSIONS:
            raise UnsupportedFeature(f"{path}: uses {UNSUPPORTED_EXTENSIONS[ext]} ({ext}); "
                                     "decompress it first (e.g. gltf-transform copy)")
    return doc


def _is_index(x: Any, n: int) -> bool:
    return isinstance(x, int) and not isinstance(x, bool) and 0 <= x < n


def check_structure(doc: dict, path: Path) -> None:
    """Refuse the malformed JSON the writer would trip over (indices, transforms, names)."""
    def bad(where: str, what: str) -> MeshFormatError:
        return MeshFormatError(f"{path}: malformed glTF: {where} {what}")

    for key in ("buffers", "bufferViews", "accessors", "meshes", "nodes", "materials",
                "images", "textures", "samplers", "skins", "animations", "scenes"):
        if not isinstance(doc.get(key, []), list) or not all(
                isinstance(x, dict) for x in doc.get(key, [])):
            raise bad(key, "is not a list of objects")
    nb = len(doc.get("buffers", []))
    for i, view in enumerate(doc.get("bufferViews", [])):
        if not _is_index(view.get("buffer"), nb):
            raise bad(f"bufferViews[{i}].buffer", "is not a valid buffer index")
        for key in ("byteOffset", "byteLength", "byteStride"):
            if key in view and not _is_index(view[key], 2**53):
                raise bad(f"bufferViews[{i}].{key}", "is not a non-negative integer")
    for i, node in enumerate(doc.get("nodes", [])):
        for key, size in (("matrix", 16), ("translation", 3), ("rotation", 4), ("scale", 3)):
            val = node.get(key)
            if val is not None and not (isinstance(val, list) and len(val) == size and all(
                    isinstance(x, (int, float)) and not isinstance(x, bool) for x in val)):
                raise bad(f"nodes[{i}].{key}", f"is not {size} numbers")
        if not isinstance(node.get("children", []), list):
            raise bad(f"nodes[{i}].children", "is not a list")
    for i, mesh in enumerate(doc.get("meshes", [])):
        names = (mesh.get("extras") or {}).get("targetNames") if isinstance(
            mesh.get("extras"), dict) else None
        if names is not None and not (isinstance(names, list) and all(
                isinstance(n, str) for n in names)):
            raise bad(f"meshes[{i}].extras.targetNames", "is not a list of strings")
        prims = mesh.get("primitives")
        if not isinstance(prims, list) or not all(isinstance(p, dict) for p in prims):
            raise bad(f"meshes[{i}].primitives", "is not a list of objects")
        for j, prim in enumerate(prims):
            if not isinstance(prim.get("targets", []), list):
                raise bad(f"meshes[{i}].primitives[{j}].targets", "is not a list")
    n_nodes, n_acc = len(doc.get("nodes", [])), len(doc.get("accessors", []))
    for i, anim in enumerate(doc.get("animations", [])):
        samplers, channels = anim.get("samplers"), anim.get("channels")
        if not isinstance(samplers, list) or not isinstance(channels, list):
            raise bad(f"animations[{i}]", "needs samplers and channels lists")
        for j, smp in enumerate(samplers):
            if not isinstance(smp, dict) or not all(_is_index(smp.get(k), n_acc)
                                                    for k in ("input", "output")):
                raise bad(f"animations[{i}].samplers[{j}]", "needs input/output accessors")
        for j, ch in enumerate(channels):
            tgt = ch.get("target") if isinstance(ch, dict) else None
            if not isinstance(tgt, dict) or not _is_index(ch.get("sampler"), len(samplers)) or (
                    "node" in tgt and not _is_index(tgt["node"], n_nodes)):
                raise bad(f"animations[{i}].channels[{j}]", "has a bad sampler or target")
    gen = doc["asset"].get("generator")
    if gen is not None and not isinstance(gen, str):
        raise bad("asset.generator", "is not a string")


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
    """(bytes, mime) of every image; (None, "") for a missing external file (warned)."""
    out: list[tuple[bytes | None, str]] = []
    for i, img in enumerate(doc.get("images", []) or []):
        mime = img.get("mimeType", "")
        if "bufferView" in img:
            out.append((buffer_view_bytes(doc, buffers, img["bufferView"], path), mime))
        elif "uri" in img:
            try:
                data, uri_mime = _resource(img["uri"], path, max_bytes, f"image {i}")
            except InputError as exc:
                if "not found" not in str(exc):
                    raise
                log.warning("%s", exc)
                out.append((None, mime))
                continue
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
        values = values.copy()
        values[idx] = sub
    if acc.get("normalized") or ctype == 5126:
        return dequantize(values, ctype)
    return values.astype(np.int64) if dtype.kind in "iu" else values


def node_matrix(node: dict) -> np.ndarray:
    """(4, 4) local transform of a node: ``matrix`` (column-major) or T @ R @ S."""
    if "matrix" in node:
        return np.asarray(node["matrix"], np.float64).reshape(4, 4).T
    t = np.asarray(node.get("translation", [0, 0, 0]), np.float64)
    x, y, z, w = np.asarray(node.get("rotation", [0, 0, 0, 1]), np.float64)
    s = np.asarray(node.get("scale", [1, 1, 1]), np.float64)
    rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                    [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                    [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    out = np.eye(4)
    out[:3, :3] = rot * s
    out[:3, 3] = t
    return out


def world_matrices(doc: dict, path: Path) -> tuple[list[int], dict[int, np.ndarray]]:
    """Depth-first node order of the default scene and each visited node's world matrix."""
    nodes = doc.get("nodes", []) or []
    scenes = doc.get("scenes", []) or []
    if scenes:
        scene = doc.get("scene", 0)
        if not 0 <= scene < len(scenes):
            raise MeshFormatError(f"{path}: default scene {scene} does not exist")
        roots = list(scenes[scene].get("nodes", []))
    else:
        children = {c for n in nodes for c in n.get("children", [])}
        roots = [i for i in range(len(nodes)) if i not in children]
    order: list[int] = []
    world: dict[int, np.ndarray] = {}
    stack = [(r, np.eye(4)) for r in reversed(roots)]
    while stack:  # one step per node of the scene graph
        i, parent = stack.pop()
        if not 0 <= i < len(nodes):
            raise MeshFormatError(f"{path}: node {i} does not exist")
        if i in world:
            raise MeshFormatError(f"{path}: node {i} appears twice in the scene graph (a cycle "
                                  "or a shared child)")
        world[i] = parent @ node_matrix(nodes[i])
        order.append(i)
        stack.extend((c, world[i]) for c in reversed(nodes[i].get("children", [])))
    return order, world


def _triangles(doc: dict, buffers: list[bytes], prim: dict, count: int, path: Path,
               where: str) -> np.ndarray:
    mode = int(prim.get("mode", 4))
    if "indices" in prim:
        idx = read_accessor(doc, buffers, prim["indices"], path).reshape(-1).astype(np.int64)
    else:
        idx = np.arange(count, dtype=np.int64)
    if mode == 4:
        if len(idx) % 3:
            raise MeshFormatError(f"{path}: {where} has {len(idx)} indices, not a multiple of 3")
        return idx.reshape(-1, 3)
    if mode in (5, 6):
        i = np.arange(max(len(idx) - 2, 0))
        if mode == 5:  # strip: {v_i, v_{i+1+i%2}, v_{i+2-i%2}}
            return np.stack([idx[i], idx[i + 1 + i % 2], idx[i + 2 - i % 2]], 1)
        return np.stack([idx[i + 1], idx[i + 2], np.full_like(i, idx[0])], 1)
    raise UnsupportedFeature(f"{path}: {where} draws points or lines (mode {mode}); only "
                             "triangle primitives can be rigged")


def _skin_world(doc: dict, buffers: list[bytes], skin_index: int, world: dict,
                path: Path) -> np.ndarray | None:
    skins = doc.get("skins", []) or []
    if not 0 <= skin_index < len(skins):
        raise MeshFormatError(f"{path}: skin {skin_index} does not exist")
    skin = skins[skin_index]
    joints = skin.get("joints", [])
    if not joints or joints[0] not in world:
        return None
    ibm = np.eye(4)
    if "inverseBindMatrices" in skin:
        ibm = read_accessor(doc, buffers, skin["inverseBindMatrices"], path)[0].reshape(4, 4).T
    return world[joints[0]] @ ibm


def _materials(doc: dict, images: list[tuple[bytes | None, str]]) -> list[Material]:
    out = []
    textures = doc.get("textures", []) or []
    for i, mat in enumerate(doc.get("materials", []) or []):
        pbr = mat.get("pbrMetallicRoughness", {}) or {}
        m = Material(name=mat.get("name") or f"material_{i}",
                     base_color=tuple(float(c) for c in pbr.get("baseColorFactor",
                                                                [1, 1, 1, 1])))
        tex = pbr.get("baseColorTexture")
        if tex and 0 <= tex.get("index", -1) < len(textures):
            src = textures[tex["index"]].get("source")
            if src is not None and 0 <= src < len(images) and images[src][0] is not None:
                m.texture, m.texture_mime = images[src]
                m.texture_name = (doc["images"][src].get("name") or
                                  Path(str(doc["images"][src].get("uri", ""))).name or None)
        out.append(m)
    return out


def parse_gltf(data: bytes, path: Path, max_bytes: int) -> Asset:
    """glTF or GLB bytes -> Asset (see the module docstring)."""
    binary = None
    if data[:4] == GLB_MAGIC:
        raw, binary = split_glb(data, path)
    elif path.suffix.lower() == ".glb":
        raise MeshFormatError(f"{path}: not a GLB file (magic {data[:4]!r}, expected b'glTF')")
    else:
        raw = data
    doc = parse_json(raw, path)
    check_structure(doc, path)
    try:
        buffers = load_buffers(doc, binary, path, max_bytes)
        images = load_images(doc, buffers, path, max_bytes)
        order, world = world_matrices(doc, path)
        meshes = doc.get("meshes", []) or []
        nodes = doc.get("nodes", []) or []
        prims: list[Primitive] = []
        seen: set[int] = set()
        for n in order:
            mi = nodes[n].get("mesh")
            if mi is None or mi in seen:
                continue
            if not 0 <= mi < len(meshes):
                raise MeshFormatError(f"{path}: node {n} uses mesh {mi}, which does not exist")
            seen.add(mi)
            mat = world[n]
            if "skin" in nodes[n]:
                rest = _skin_world(doc, buffers, nodes[n]["skin"], world, path)
                mat = rest if rest is not None else mat
            mesh = meshes[mi]
            for pi, prim in enumerate(mesh.get("primitives", [])):
                where = f"mesh {mi} primitive {pi}"
                attrs = prim.get("attributes", {})
                if "POSITION" not in attrs:
                    raise MeshFormatError(f"{path}: {where} has no POSITION attribute")
                for ext in (prim.get("extensions") or {}):
                    if ext in UNSUPPORTED_EXTENSIONS:
                        raise UnsupportedFeature(f"{path}: {where} uses "
                                                 f"{UNSUPPORTED_EXTENSIONS[ext]} ({ext})")
                pos = read_accessor(doc, buffers, attrs["POSITION"], path).astype(np.float64)
                if pos.shape[1] != 3:
                    raise MeshFormatError(f"{path}: {where} POSITION is not VEC3")
                p = Primitive(positions=pos,
                              triangles=_triangles(doc, buffers, prim, len(pos), path, where),
                              world=mat.copy(), material=prim.get("material"),
                              name=mesh.get("name") or f"mesh_{mi}", mesh_index=mi,
                              primitive_index=pi)
                for key, field_name, width in (("TEXCOORD_0", "uv", 2), ("NORMAL", "normals", 3),
                                               ("COLOR_0", "colors", None)):
                    if key in attrs:
                        arr = read_accessor(doc, buffers, attrs[key], path).astype(np.float64)
                        if len(arr) != len(pos):
                            raise MeshFormatError(f"{path}: {where} {key} has {len(arr)} "
                                                  f"entries, POSITION has {len(pos)}")
                        if key == "COLOR_0" and arr.shape[1] == 3:
                            arr = np.c_[arr, np.ones(len(arr))]
                        setattr(p, field_name, arr[:, :width] if width else arr)
                prims.append(p)
        materials = _materials(doc, images)
    except (KeyError, TypeError, AttributeError, IndexError, ValueError, OverflowError) as exc:
        raise MeshFormatError(f"{path}: malformed glTF structure ({type(exc).__name__}: "
                              f"{exc})") from None
    document = _pygltf(doc, path)
    return Asset(path=path, format="glb" if binary is not None or path.suffix.lower() == ".glb"
                 else "gltf", primitives=prims, materials=materials,
                 document=document, meta={"gltf_json": doc, "gltf_buffers": buffers,
                                          "gltf_images": images})


def _pygltf(doc: dict, path: Path) -> Any:
    import pygltflib

    try:
        return pygltflib.GLTF2().from_json(json.dumps(doc))
    except Exception as exc:  # noqa: BLE001 - pygltflib raises anything on odd JSON
        raise MeshFormatError(f"{path}: glTF JSON does not match the schema "
                              f"({type(exc).__name__}: {exc})") from None


def load_gltf(path: Path, max_bytes: int) -> Asset:
    """Read a .gltf (with its external/data: resources) or a .glb."""
    return parse_gltf(read_file_limited(path, max_bytes), path, max_bytes)
