"""glTF document checks done at load time, before any data is read.

The writer returns the input document with targets added, so whatever is invalid in the
input would reach the output. What this tool cannot represent is refused here with the file
name and the JSON field: nesting deeper than :data:`MAX_JSON_DEPTH`, NaN/Infinity anywhere,
bad indices, accessor and bufferView fields the spec forbids, attribute component types the
spec does not allow, non-finite or degenerate node transforms.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from toporig_cli.errors import MeshFormatError

MAX_JSON_DEPTH = 64
"""Deepest JSON nesting accepted (real glTF files stay under 15; Python's parser and copier
recurse, so thousands of levels would crash them)."""

COMPONENT_SIZES = {5120: 1, 5121: 1, 5122: 2, 5123: 2, 5125: 4, 5126: 4}
TYPE_SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
UNIT_QUATERNION_TOLERANCE = 0.00769  # the Khronos validator's threshold for unit length

FLOAT, UBYTE, USHORT, UINT, BYTE, SHORT = 5126, 5121, 5123, 5125, 5120, 5122
# (componentType, normalized) the core spec allows per attribute, and what
# KHR_mesh_quantization adds. Types: allowed accessor types.
_ATTRIBUTES: dict[str, tuple[set[str], set[tuple[int, bool]], set[tuple[int, bool]]]] = {
    "POSITION": ({"VEC3"}, {(FLOAT, False)},
                 {(BYTE, False), (BYTE, True), (UBYTE, False), (UBYTE, True), (SHORT, False),
                  (SHORT, True), (USHORT, False), (USHORT, True)}),
    "NORMAL": ({"VEC3"}, {(FLOAT, False)}, {(BYTE, True), (SHORT, True)}),
    "TEXCOORD": ({"VEC2"}, {(FLOAT, False), (UBYTE, True), (USHORT, True)},
                 {(BYTE, False), (BYTE, True), (UBYTE, False), (SHORT, False), (SHORT, True),
                  (USHORT, False)}),
    "COLOR": ({"VEC3", "VEC4"}, {(FLOAT, False), (UBYTE, True), (USHORT, True)}, set()),
}
_COMPONENT_NAMES = {BYTE: "byte", UBYTE: "unsigned byte", SHORT: "short",
                    USHORT: "unsigned short", UINT: "unsigned int", FLOAT: "float"}


def _bad(path: Path, where: str, what: str) -> MeshFormatError:
    return MeshFormatError(f"{path}: malformed glTF: {where} {what}")


def is_index(x: Any, n: int) -> bool:
    """A JSON integer (not a bool) in [0, n)."""
    return isinstance(x, int) and not isinstance(x, bool) and 0 <= x < n


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def check_json_values(doc: Any, path: Path) -> None:
    """Refuse nesting deeper than MAX_JSON_DEPTH and NaN/Infinity (JSON has neither; Python's
    parser accepts them), naming the JSON pointer. Iterative, so depth cannot crash it."""
    stack: list[tuple[Any, str, int]] = [(doc, "", 0)]
    while stack:
        node, pointer, depth = stack.pop()
        if depth > MAX_JSON_DEPTH:
            raise MeshFormatError(f"{path}: glTF JSON is nested more than {MAX_JSON_DEPTH} "
                                  f"levels deep (at {pointer[:80]}...)")
        if isinstance(node, dict):
            stack.extend((v, f"{pointer}/{k}", depth + 1) for k, v in node.items())
        elif isinstance(node, list):
            stack.extend((v, f"{pointer}/{i}", depth + 1) for i, v in enumerate(node))
        elif isinstance(node, float) and not math.isfinite(node):
            raise MeshFormatError(f"{path}: glTF JSON {pointer or '/'} is {node!r}; JSON "
                                  "numbers must be finite")


def check_structure(doc: dict, path: Path) -> None:
    """Refuse the malformed JSON the reader or writer would trip over or pass through."""
    for key in ("buffers", "bufferViews", "accessors", "meshes", "nodes", "materials",
                "images", "textures", "samplers", "skins", "animations", "scenes"):
        if not isinstance(doc.get(key, []), list) or not all(
                isinstance(x, dict) for x in doc.get(key, [])):
            raise _bad(path, key, "is not a list of objects")
    _check_buffer_views(doc, path)
    _check_accessors(doc, path)
    _check_nodes(doc, path)
    _check_meshes(doc, path)
    _check_animations(doc, path)
    _check_references(doc, path)
    for i, img in enumerate(doc.get("images", [])):
        if "uri" in img and (not isinstance(img["uri"], str) or not img["uri"].strip()):
            raise _bad(path, f"images[{i}].uri", "is not a non-empty string")
    gen = doc["asset"].get("generator")
    if gen is not None and not isinstance(gen, str):
        raise _bad(path, "asset.generator", "is not a string")


def _check_buffer_views(doc: dict, path: Path) -> None:
    nb = len(doc.get("buffers", []))
    for i, view in enumerate(doc.get("bufferViews", [])):
        if not is_index(view.get("buffer"), nb):
            raise _bad(path, f"bufferViews[{i}].buffer", "is not a valid buffer index")
        for key in ("byteOffset", "byteLength", "byteStride"):
            if key in view and not is_index(view[key], 2**53):
                raise _bad(path, f"bufferViews[{i}].{key}", "is not a non-negative integer")
        stride = view.get("byteStride")
        if stride is not None and not (4 <= stride <= 252 and stride % 4 == 0):
            raise _bad(path, f"bufferViews[{i}].byteStride", f"is {stride}; glTF allows "
                       "multiples of 4 from 4 to 252")


def _check_accessors(doc: dict, path: Path) -> None:
    views = doc.get("bufferViews", [])
    for i, acc in enumerate(doc.get("accessors", [])):
        where = f"accessors[{i}]"
        ctype, kind = acc.get("componentType"), acc.get("type")
        if not is_index(ctype, 2**16) or ctype not in COMPONENT_SIZES:
            raise _bad(path, f"{where}.componentType", f"is {ctype!r}; expected one of "
                       f"{', '.join(map(str, COMPONENT_SIZES))} (a JSON integer)")
        if not isinstance(kind, str) or kind not in TYPE_SIZES:
            raise _bad(path, f"{where}.type", f"is {kind!r}; expected one of "
                       f"{', '.join(TYPE_SIZES)}")
        if not is_index(acc.get("count"), 2**32) or acc["count"] < 1:
            raise _bad(path, f"{where}.count", "is not a positive integer")
        norm = acc.get("normalized", False)
        if not isinstance(norm, bool) or (norm and ctype in (FLOAT, UINT)):
            raise _bad(path, f"{where}.normalized", f"is {norm!r} for "
                       f"{_COMPONENT_NAMES[ctype]} components")
        offset = acc.get("byteOffset", 0)
        if not is_index(offset, 2**53) or offset % COMPONENT_SIZES[ctype]:
            raise _bad(path, f"{where}.byteOffset", "is not a non-negative multiple of the "
                       "component size")
        if "bufferView" in acc and not is_index(acc["bufferView"], len(views)):
            raise _bad(path, f"{where}.bufferView", "is not a valid bufferView index")
        for key in ("min", "max"):
            val = acc.get(key)
            if val is not None and not (isinstance(val, list) and len(val) == TYPE_SIZES[kind]
                                        and all(_is_number(x) for x in val)):
                raise _bad(path, f"{where}.{key}", f"is not {TYPE_SIZES[kind]} numbers")
        sparse = acc.get("sparse")
        if sparse is not None:
            _check_sparse(sparse, acc["count"], len(views), path, f"{where}.sparse")


def _check_sparse(sparse: Any, count: int, n_views: int, path: Path, where: str) -> None:
    if not isinstance(sparse, dict):
        raise _bad(path, where, "is not an object")
    n = sparse.get("count")
    if not is_index(n, count + 1) or n < 1:
        raise _bad(path, f"{where}.count", f"is {n!r}; expected 1 to the accessor's {count}")
    for key in ("indices", "values"):
        part = sparse.get(key)
        if not isinstance(part, dict) or not is_index(part.get("bufferView"), n_views):
            raise _bad(path, f"{where}.{key}", "needs a valid bufferView")
        if "byteOffset" in part and not is_index(part["byteOffset"], 2**53):
            raise _bad(path, f"{where}.{key}.byteOffset", "is not a non-negative integer")
    if sparse["indices"].get("componentType") not in (UBYTE, USHORT, UINT):
        raise _bad(path, f"{where}.indices.componentType", "is not 5121, 5123 or 5125")


def _check_nodes(doc: dict, path: Path) -> None:
    for i, node in enumerate(doc.get("nodes", [])):
        for key, size in (("matrix", 16), ("translation", 3), ("rotation", 4), ("scale", 3)):
            val = node.get(key)
            if val is not None and not (isinstance(val, list) and len(val) == size and all(
                    _is_number(x) and math.isfinite(x) for x in val)):
                raise _bad(path, f"nodes[{i}].{key}", f"is not {size} finite numbers")
        if "matrix" in node:
            if any(k in node for k in ("translation", "rotation", "scale")):
                raise _bad(path, f"nodes[{i}]", "has both a matrix and translation/rotation/"
                           "scale")
            _check_matrix(node["matrix"], path, f"nodes[{i}].matrix")
        rot = node.get("rotation")
        if rot is not None:
            norm = math.sqrt(sum(float(x) * float(x) for x in rot))
            if abs(norm - 1.0) > UNIT_QUATERNION_TOLERANCE:
                raise _bad(path, f"nodes[{i}].rotation", f"has length {norm:.4g}; a rotation "
                           "quaternion must be of unit length")
        scale = node.get("scale")
        if scale is not None and any(abs(float(x)) > 1e15 for x in scale):
            raise _bad(path, f"nodes[{i}].scale", f"is {scale}; beyond 1e15 the transformed "
                       "mesh overflows float32")
        if not isinstance(node.get("children", []), list):
            raise _bad(path, f"nodes[{i}].children", "is not a list")


def _check_matrix(m: list, path: Path, where: str) -> None:
    """A column-major 4x4 that is an affine transform with an invertible linear part."""
    if [float(x) for x in (m[3], m[7], m[11], m[15])] != [0.0, 0.0, 0.0, 1.0]:
        raise _bad(path, where, "is not an affine transform (its last row is not 0 0 0 1)")
    a = [[float(m[c * 4 + r]) for c in range(3)] for r in range(3)]
    det = (a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1])
           - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
           + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0]))
    if not math.isfinite(det) or abs(det) < 1e-30:
        raise _bad(path, where, f"is degenerate (determinant {det:.3g})")


def _check_meshes(doc: dict, path: Path) -> None:
    accessors = doc.get("accessors", [])
    quantized = "KHR_mesh_quantization" in (doc.get("extensionsUsed") or [])
    for i, mesh in enumerate(doc.get("meshes", [])):
        names = (mesh.get("extras") or {}).get("targetNames") if isinstance(
            mesh.get("extras"), dict) else None
        if names is not None and not (isinstance(names, list) and all(
                isinstance(n, str) for n in names)):
            raise _bad(path, f"meshes[{i}].extras.targetNames", "is not a list of strings")
        prims = mesh.get("primitives")
        if not isinstance(prims, list) or not all(isinstance(p, dict) for p in prims):
            raise _bad(path, f"meshes[{i}].primitives", "is not a list of objects")
        for j, prim in enumerate(prims):
            where = f"meshes[{i}].primitives[{j}]"
            targets = prim.get("targets", [])
            if not isinstance(targets, list) or not all(
                    isinstance(t, dict) and all(is_index(a, len(accessors)) for a in t.values())
                    for t in targets):
                raise _bad(path, f"{where}.targets", "is not a list of attribute -> accessor "
                           "objects")
            attrs = prim.get("attributes", {})
            if not isinstance(attrs, dict):
                raise _bad(path, f"{where}.attributes", "is not an object")
            for name, index in attrs.items():
                _check_attribute(accessors, name, index, quantized, path,
                                 f"{where}.attributes.{name}")
            if "indices" in prim:
                index = prim["indices"]
                if not is_index(index, len(accessors)):
                    raise _bad(path, f"{where}.indices", "is not a valid accessor index")
                acc = accessors[index]
                if acc["componentType"] not in (UBYTE, USHORT, UINT) or acc.get("normalized") \
                        or acc["type"] != "SCALAR":
                    raise _bad(path, f"{where}.indices", f"(accessor {index}) is not "
                               "unnormalized unsigned byte/short/int scalars")


def _check_attribute(accessors: list, name: str, index: Any, quantized: bool, path: Path,
                     where: str) -> None:
    if not is_index(index, len(accessors)):
        raise _bad(path, where, "is not a valid accessor index")
    base = name.split("_")[0] if name.startswith(("TEXCOORD_", "COLOR_")) else name
    if base not in _ATTRIBUTES:
        return
    kinds, core, extra = _ATTRIBUTES[base]
    acc = accessors[index]
    form = (acc["componentType"], bool(acc.get("normalized", False)))
    if acc["type"] not in kinds:
        raise _bad(path, where, f"(accessor {index}) is {acc['type']}; {name} must be "
                   f"{' or '.join(sorted(kinds))}")
    if form not in core and not (quantized and form in extra):
        label = ("normalized " if form[1] else "") + _COMPONENT_NAMES[form[0]]
        allowed = ", ".join(("normalized " if n else "") + _COMPONENT_NAMES[c]
                            for c, n in sorted(core))
        raise _bad(path, where, f"(accessor {index}) holds {label} components; {name} allows "
                   f"{allowed}" + ("" if quantized or not extra else
                                   " (more with KHR_mesh_quantization)"))


_TEXTURE_SLOTS = ("normalTexture", "occlusionTexture", "emissiveTexture")
_PBR_SLOTS = ("baseColorTexture", "metallicRoughnessTexture")


def _references(doc: dict):
    """(JSON place, value, what it must index) of every reference the output keeps as is."""
    for i, node in enumerate(doc.get("nodes", [])):
        for key, target in (("mesh", "meshes"), ("skin", "skins"), ("camera", "cameras")):
            if key in node:
                yield f"nodes[{i}].{key}", node[key], target
        for j, child in enumerate(node.get("children", [])):
            yield f"nodes[{i}].children[{j}]", child, "nodes"
    for i, scene in enumerate(doc.get("scenes", [])):
        for j, n in enumerate(scene.get("nodes", []) if isinstance(scene.get("nodes", []), list)
                              else [None]):
            yield f"scenes[{i}].nodes[{j}]", n, "nodes"
    if "scene" in doc:
        yield "scene", doc["scene"], "scenes"
    for i, mesh in enumerate(doc.get("meshes", [])):
        for j, prim in enumerate(mesh.get("primitives", [])):
            if "material" in prim:
                yield f"meshes[{i}].primitives[{j}].material", prim["material"], "materials"
    for i, tex in enumerate(doc.get("textures", [])):
        for key, target in (("source", "images"), ("sampler", "samplers")):
            if key in tex:
                yield f"textures[{i}].{key}", tex[key], target
    for i, img in enumerate(doc.get("images", [])):
        if "bufferView" in img:
            yield f"images[{i}].bufferView", img["bufferView"], "bufferViews"
    for i, mat in enumerate(doc.get("materials", [])):
        pbr = mat.get("pbrMetallicRoughness") or {}
        slots = [(f"materials[{i}].{k}", mat.get(k)) for k in _TEXTURE_SLOTS] + [
            (f"materials[{i}].pbrMetallicRoughness.{k}", pbr.get(k) if isinstance(pbr, dict)
             else None) for k in _PBR_SLOTS]
        for where, slot in slots:
            if slot is not None:
                yield f"{where}.index", slot.get("index") if isinstance(slot, dict) else slot, \
                    "textures"
    for i, skin in enumerate(doc.get("skins", [])):
        for j, joint in enumerate(skin.get("joints", []) if isinstance(skin.get("joints"), list)
                                  else [None]):
            yield f"skins[{i}].joints[{j}]", joint, "nodes"
        for key, target in (("skeleton", "nodes"), ("inverseBindMatrices", "accessors")):
            if key in skin:
                yield f"skins[{i}].{key}", skin[key], target


def _check_references(doc: dict, path: Path) -> None:
    """Every index the output keeps must point at something (the validator's
    UNRESOLVED_REFERENCE), and a primitive's mode must be one of glTF's seven."""
    for where, value, target in _references(doc):
        if not is_index(value, len(doc.get(target, []) or [])):
            raise _bad(path, where, f"is {value!r}, not an index into {target}")
    for i, mesh in enumerate(doc.get("meshes", [])):
        for j, prim in enumerate(mesh.get("primitives", [])):
            if "mode" in prim and not is_index(prim["mode"], 7):
                raise _bad(path, f"meshes[{i}].primitives[{j}].mode", f"is {prim['mode']!r}, "
                           "not 0-6")


def _check_animations(doc: dict, path: Path) -> None:
    n_nodes, n_acc = len(doc.get("nodes", [])), len(doc.get("accessors", []))
    for i, anim in enumerate(doc.get("animations", [])):
        samplers, channels = anim.get("samplers"), anim.get("channels")
        if not isinstance(samplers, list) or not isinstance(channels, list):
            raise _bad(path, f"animations[{i}]", "needs samplers and channels lists")
        for j, smp in enumerate(samplers):
            if not isinstance(smp, dict) or not all(is_index(smp.get(k), n_acc)
                                                    for k in ("input", "output")):
                raise _bad(path, f"animations[{i}].samplers[{j}]", "needs input/output "
                           "accessors")
        for j, ch in enumerate(channels):
            tgt = ch.get("target") if isinstance(ch, dict) else None
            if not isinstance(tgt, dict) or not is_index(ch.get("sampler"), len(samplers)) or (
                    "node" in tgt and not is_index(tgt["node"], n_nodes)):
                raise _bad(path, f"animations[{i}].channels[{j}]", "has a bad sampler or "
                           "target")
