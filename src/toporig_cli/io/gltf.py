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

import json
import logging
import struct
from pathlib import Path
from typing import Any

import numpy as np

from toporig_cli.core.asset import Asset, Material, Primitive
from toporig_cli.errors import MeshFormatError, UnsupportedFeature
from toporig_cli.io import read_file_limited
from toporig_cli.io.gltf_checks import check_json_values, check_structure
from toporig_cli.io.gltf_data import (dequantize, load_buffers, load_images, read_accessor,
                                      sniff_mime)

log = logging.getLogger(__name__)

GLB_MAGIC = b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942
UNSUPPORTED_EXTENSIONS = {"KHR_draco_mesh_compression": "Draco mesh compression",
                          "EXT_meshopt_compression": "meshopt compression"}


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
    except RecursionError:
        raise MeshFormatError(f"{path}: glTF JSON is nested too deeply to parse") from None
    except ValueError as exc:  # e.g. an integer of more than 4300 digits
        raise MeshFormatError(f"{path}: corrupt glTF JSON ({exc})") from None
    check_json_values(doc, path)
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
    try:
        check_structure(doc, path)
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
                _check_bounds(doc, attrs["POSITION"], pos, path, where)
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
                        if key == "COLOR_0":
                            _check_unit_range(arr, path, f"{where} COLOR_0")
                            if arr.shape[1] == 3:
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


def _check_unit_range(values: np.ndarray, path: Path, what: str) -> None:
    """Colours are in [0, 1] (the spec's range; the validator refuses others)."""
    lo, hi = float(values.min(initial=0.0)), float(values.max(initial=0.0))
    if lo < 0.0 or hi > 1.0:
        raise MeshFormatError(f"{path}: {what} holds values from {lo:.4g} to {hi:.4g}; "
                              "colours must lie in [0, 1]")


def _check_bounds(doc: dict, index: int, pos: np.ndarray, path: Path, where: str) -> None:
    """POSITION ``min``/``max`` must be the data's own bounds (the output keeps them)."""
    acc = doc["accessors"][index]
    if not len(pos) or not np.isfinite(pos).all():
        return  # check_asset names the NaN/inf
    actual = {"min": pos.min(0), "max": pos.max(0)}
    for key in ("min", "max"):
        if key not in acc:
            continue
        declared = np.asarray(acc[key], np.float64)
        tol = 1e-6 * np.maximum(np.abs(actual[key]), 1e-30) + 1e-30
        if not np.all(np.abs(declared - actual[key]) <= tol):
            raise MeshFormatError(f"{path}: {where} POSITION accessor {index} declares {key} "
                                  f"{acc[key]} but its data's {key} is "
                                  f"{[float(f'{x:.6g}') for x in actual[key]]}")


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


__all__ = ["dequantize", "load_gltf", "node_matrix", "parse_gltf", "read_accessor", "sniff_mime",
           "split_glb", "world_matrices"]  # the accessor helpers live in gltf_data
