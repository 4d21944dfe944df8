"""glTF 2.0 writer: the input asset plus morph targets, as GLB (default) or .gltf + .bin.

Dimension letters: K new targets, N vertices of one primitive, V welded vertices.

- glTF/GLB input: the output is the input JSON with targets added; nodes, materials, images,
  samplers, extensions, skins, animations and existing targets are kept (existing targets stay
  first, new ones are appended). All buffers are merged into one (the GLB BIN chunk, or
  ``<out>.bin``) and external or ``data:`` images are embedded as bufferViews, so the output is
  self-contained wherever it is written. Animation samplers that drive morph weights and
  ``node.weights`` are padded with zeros for the new targets.
- OBJ/PLY input: a new document, one mesh with one primitive per input primitive, triangles
  and UVs exactly as read, materials (base color, alpha, base-color texture embedded) from the
  MTL. Normals are re-normalized (the validator requires unit normals); a primitive with
  zero-length normals is written without NORMAL.
- Targets: the caller gives world-space deltas per primitive; POSITION deltas are written in
  the primitive's local frame (``inv(world[:3, :3]) @ d``), NORMAL deltas (for primitives
  with normals) are the change of area-weighted normals of the displaced welded mesh, mapped
  to the local frame. Each target accessor is sparse when that is smaller, or has no data at all
  when the target does not move the primitive. Names go to ``mesh.extras.targetNames``
  (three.js, Blender), ``mesh.weights`` are zeros. Float deltas are written even for
  KHR_mesh_quantization input (the extension allows float targets).
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from toporig_cli import __version__
from toporig_cli.core.asset import Asset, Material
from toporig_cli.core.files import atomic_write_bytes
from toporig_cli.core.weld import WeldedMesh, weld
from toporig_cli.errors import ExportError
from toporig_cli.export.gltf_document import (ELEMENT_ARRAY_BUFFER, BufferBuilder,
                                              glb_bytes, input_document, prune_empty)
from toporig_cli.core.geometry import vertex_normals
from toporig_cli.io.gltf import read_accessor
from toporig_cli.rig.targets import ExtraPrimitive

log = logging.getLogger(__name__)

NORMAL_CHUNK = 8
"""Targets whose displaced normals are computed at once (bounds temporary memory)."""


def _check_targets(asset: Asset, targets: Sequence[np.ndarray], names: Sequence[str]) -> int:
    if len(targets) != len(asset.primitives):
        raise ExportError(f"got targets for {len(targets)} primitives, the asset has "
                          f"{len(asset.primitives)}")
    k = len(names)
    if len(set(names)) != k:
        raise ExportError("target names must be unique")
    for i, (t, p) in enumerate(zip(targets, asset.primitives)):
        if t.shape != (k, len(p.positions), 3):
            raise ExportError(f"targets of primitive {i} have shape {t.shape}, expected "
                              f"({k}, {len(p.positions)}, 3)")
        if not np.isfinite(t).all():
            raise ExportError(f"targets of primitive {i} contain NaN/inf")
    return k


def _local_linear_inverse(world: np.ndarray, what: str) -> np.ndarray:
    lin = world[:3, :3]
    if abs(np.linalg.det(lin)) < 1e-12:
        raise ExportError(f"{what}: its node transform is singular; cannot express deltas in "
                          "its local frame")
    return np.linalg.inv(lin)


def local_deltas(asset: Asset, targets: Sequence[np.ndarray]) -> list[np.ndarray]:
    """World-space deltas (K, N_p, 3) -> the primitives' local frames: ``d @ inv(L).T``
    (float64; a primitive whose node has no rotation or scale, the common case, is only
    copied)."""
    out = []
    for i, (t, p) in enumerate(zip(targets, asset.primitives)):
        inv = _local_linear_inverse(p.world, f"primitive {i}")
        out.append(np.array(t, np.float64) if np.array_equal(inv, np.eye(3)) else t @ inv.T)
    return out


def normal_deltas(asset: Asset, targets: Sequence[np.ndarray],
                  welded: WeldedMesh | None = None) -> list[np.ndarray | None]:
    """Local-frame NORMAL deltas (K, N_p, 3) per primitive with normals (None without).

    Computed on the welded mesh: normals of (neutral + delta) minus neutral normals, so split
    copies of a vertex get the same change; mapped to the local frame with ``n @ L``."""
    if not any(p.normals is not None for p in asset.primitives):
        return [None] * len(asset.primitives)
    w = welded if welded is not None else weld(asset)
    k = targets[0].shape[0] if targets else 0
    dw = np.zeros((k, len(w.vertices), 3))
    for t, m in zip(targets, w.corner_maps):
        dw[:, m] = t
    n0 = vertex_normals(w.vertices, w.faces)
    nk = np.empty_like(dw)
    for start in range(0, k, NORMAL_CHUNK):  # bounded memory: (chunk, F, 3) temporaries
        nk[start:start + NORMAL_CHUNK] = vertex_normals(
            w.vertices[None] + dw[start:start + NORMAL_CHUNK], w.faces)
    out: list[np.ndarray | None] = []
    for p, m in zip(asset.primitives, w.corner_maps):
        if p.normals is None or k == 0:
            out.append(None if p.normals is None else np.zeros((0, len(p.positions), 3)))
            continue
        lin = p.world[:3, :3]
        l0 = n0[m] @ lin
        lk = nk[:, m] @ lin
        l0 = np.divide(l0, np.linalg.norm(l0, axis=-1, keepdims=True), out=np.zeros_like(l0),
                       where=np.linalg.norm(l0, axis=-1, keepdims=True) > 0)
        nlk = np.linalg.norm(lk, axis=-1, keepdims=True)
        lk = np.divide(lk, nlk, out=np.zeros_like(lk), where=nlk > 0)
        d = lk - l0
        d[:, (np.linalg.norm(l0, axis=-1) == 0)] = 0.0
        out.append(d)
    return out


def write_gltf(asset: Asset, targets: Sequence[np.ndarray], names: Sequence[str],
               out_path: str | os.PathLike, *, binary: bool | None = None,
               extra_primitives: Sequence[ExtraPrimitive] = (), normals: bool = True,
               welded: WeldedMesh | None = None, sparse: bool = True) -> list[Path]:
    """Write ``asset`` with K morph targets added; returns the files written.

    Args:
        asset: what ``load_asset`` returned.
        targets: per primitive, (K, N_p, 3) float world-space deltas (e.g. from
            ``WeldedMesh.scatter``); zeros are fine.
        names: the K target names (unique).
        out_path: ``.glb`` or ``.gltf`` (then ``<stem>.bin`` is written beside it).
        binary: GLB or not; None (default) follows the suffix (``.gltf`` -> JSON + .bin).
        extra_primitives: new pieces appended as one new mesh + node carrying the same targets.
        normals: also write NORMAL deltas for primitives that have normals.
        welded: the asset's welded view if already computed (for NORMAL deltas).
        sparse: allow sparse / data-less target accessors (False: every target dense, for
            importers without sparse support).
    """
    out = Path(out_path)
    if binary is None:
        binary = out.suffix.lower() != ".gltf"
    if binary != (out.suffix.lower() == ".glb") and out.suffix.lower() in (".glb", ".gltf"):
        raise ExportError(f"{out}: suffix does not match binary={binary}")
    bin_path = out.with_suffix(".bin")
    protected = {asset.path.resolve()}
    if asset.format == "gltf":
        for buf in asset.meta.get("gltf_json", {}).get("buffers", []):
            if buf.get("uri") and not str(buf["uri"]).startswith("data:"):
                protected.add((asset.path.parent / buf["uri"]).resolve())
    for p in ([out] if binary else [out, bin_path]):
        if p.resolve() in protected:
            raise ExportError(f"{p}: refusing to overwrite an input file")
    k = _check_targets(asset, targets, names)
    for e in extra_primitives:
        if e.deltas is not None and e.deltas.shape != (k, len(e.positions), 3):
            raise ExportError(f"extra primitive {e.name!r}: deltas have shape {e.deltas.shape}, "
                              f"expected ({k}, {len(e.positions)}, 3)")
    local = local_deltas(asset, targets)
    nrm = normal_deltas(asset, targets, welded) if normals and k else [None] * len(local)
    if asset.format in ("gltf", "glb") and asset.meta.get("gltf_json") is not None:
        try:
            doc, builder = input_document(asset, sparse)
            _add_targets_to_input(doc, builder, asset, local, nrm, list(names))
        except (KeyError, TypeError, AttributeError, IndexError, ValueError) as exc:
            raise ExportError(f"{asset.path}: cannot add targets to this glTF, it is malformed "
                              f"({type(exc).__name__}: {exc}); see `toporig validate`") from None
    else:
        doc, builder = _new_document(asset, local, nrm, list(names), sparse)
    if extra_primitives:
        _add_extras(doc, builder, extra_primitives, list(names))
    blob = builder.blob()
    doc["buffers"] = [{"byteLength": len(blob)}] if blob else []
    if not blob:
        doc.pop("bufferViews", None)
    gen = f"toporig {__version__}"
    doc.setdefault("asset", {"version": "2.0"})
    doc["asset"]["generator"] = (f"{doc['asset']['generator']}; {gen}"
                                 if doc["asset"].get("generator") and gen not in
                                 doc["asset"]["generator"] else gen)
    prune_empty(doc)
    if binary:
        atomic_write_bytes(out, glb_bytes(doc, blob))
        return [out]
    if blob:
        doc["buffers"][0]["uri"] = bin_path.name
        atomic_write_bytes(bin_path, blob)
    atomic_write_bytes(out, json.dumps(doc, indent=1).encode("utf-8"))
    return [out, bin_path] if blob else [out]


def _add_targets_to_input(doc: dict, builder: BufferBuilder, asset: Asset, local: list[np.ndarray],
                          nrm: list[np.ndarray | None], names: list[str]) -> None:
    k = len(names)
    if k == 0:
        return
    meshes = doc.get("meshes", [])
    touched: dict[int, int] = {}  # mesh index -> existing target count
    for p, d, nd in zip(asset.primitives, local, nrm):
        mesh = meshes[p.mesh_index]
        prim = mesh["primitives"][p.primitive_index]
        old = prim.setdefault("targets", [])
        touched.setdefault(p.mesh_index, len(old))
        if len(old) != touched[p.mesh_index]:
            raise ExportError(f"{asset.path}: mesh {p.mesh_index} primitives have different "
                              "numbers of existing targets")
        for j in range(k):
            tgt = {"POSITION": builder.delta_accessor(d[j])}
            if nd is not None and "NORMAL" in prim.get("attributes", {}):
                tgt["NORMAL"] = builder.delta_accessor(nd[j])
            old.append(tgt)
    for mi, n_old in touched.items():
        mesh = meshes[mi]
        extras = mesh.get("extras")
        if extras is not None and not isinstance(extras, dict):
            log.warning("mesh %d: non-object extras replaced by {'targetNames': ...}", mi)
            extras = None
        extras = dict(extras or {})
        old_names = list(extras.get("targetNames") or [])
        if len(old_names) != n_old:
            old_names = (old_names + [f"target_{i}" for i in range(n_old)])[:n_old]
        clash = sorted(set(old_names) & set(names))
        if clash:
            raise ExportError(f"{asset.path}: mesh {mi} already has targets named "
                              f"{', '.join(clash[:5])}; remove them before rigging again")
        extras["targetNames"] = old_names + names
        mesh["extras"] = extras
        weights = list(mesh.get("weights") or [0.0] * n_old)
        mesh["weights"] = weights + [0.0] * k
        for node in doc.get("nodes", []):
            if node.get("mesh") == mi and "weights" in node:
                node["weights"] = list(node["weights"]) + [0.0] * k
    _pad_weight_animations(doc, builder, asset, touched, k)


def _pad_weight_animations(doc: dict, builder: BufferBuilder, asset: Asset, touched: dict[int, int],
                           k: int) -> None:
    """Animated morph weights: append k zero columns to each sampler output."""
    nodes = doc.get("nodes", [])
    buffers = asset.meta.get("gltf_buffers", [])
    original = asset.meta["gltf_json"]
    done: dict[int, int] = {}
    for anim in doc.get("animations", []):
        for ch in anim.get("channels", []):
            tgt = ch.get("target", {})
            node = tgt.get("node")
            if tgt.get("path") != "weights" or node is None or node >= len(nodes):
                continue
            mi = nodes[node].get("mesh")
            if mi not in touched:
                continue
            sampler = anim["samplers"][ch["sampler"]]
            acc = sampler["output"]
            if acc not in done:
                vals = read_accessor(original, buffers, acc, asset.path).reshape(-1)
                n_old = touched[mi]
                if n_old == 0 or len(vals) % n_old:
                    raise ExportError(f"{asset.path}: animation output accessor {acc} does not "
                                      f"hold a multiple of {n_old} weights")
                table = np.c_[vals.reshape(-1, n_old), np.zeros((len(vals) // n_old, k))]
                done[acc] = builder.accessor(table.reshape(-1).astype(np.float32), "SCALAR",
                                             target=None)
            sampler["output"] = done[acc]


def _material_json(doc: dict, builder: BufferBuilder, mat: Material, textured: bool) -> int:
    pbr: dict[str, Any] = {"baseColorFactor": [float(c) for c in mat.base_color],
                           "metallicFactor": 0.0, "roughnessFactor": 1.0}
    if textured and mat.texture is not None:
        doc.setdefault("images", []).append({"bufferView": builder.view(mat.texture),
                                             "mimeType": mat.texture_mime or "image/png",
                                             **({"name": mat.texture_name}
                                                if mat.texture_name else {})})
        samplers = doc.setdefault("samplers", [])
        if not samplers:
            samplers.append({"magFilter": 9729, "minFilter": 9987, "wrapS": 10497,
                             "wrapT": 10497})
        doc.setdefault("textures", []).append({"sampler": 0, "source": len(doc["images"]) - 1})
        pbr["baseColorTexture"] = {"index": len(doc["textures"]) - 1}
    entry: dict[str, Any] = {"name": mat.name, "pbrMetallicRoughness": pbr}
    if mat.base_color[3] < 1.0:
        entry["alphaMode"] = "BLEND"
    doc.setdefault("materials", []).append(entry)
    return len(doc["materials"]) - 1


def _primitive_json(builder: BufferBuilder, positions: np.ndarray, triangles: np.ndarray,
                    uv: np.ndarray | None, normals: np.ndarray | None,
                    colors: np.ndarray | None, what: str) -> dict:
    attrs = {"POSITION": builder.accessor(positions.astype(np.float32), "VEC3", minmax=True)}
    if normals is not None:
        length = np.linalg.norm(normals, axis=1, keepdims=True)
        if (length > 1e-12).all():
            attrs["NORMAL"] = builder.accessor((normals / length).astype(np.float32), "VEC3")
        else:
            log.warning("%s: some normals have zero length; writing it without NORMAL", what)
    if uv is not None:
        attrs["TEXCOORD_0"] = builder.accessor(uv.astype(np.float32), "VEC2")
    if colors is not None:
        attrs["COLOR_0"] = builder.accessor(np.clip(colors, 0, 1).astype(np.float32), "VEC4")
    idx_type = np.uint16 if len(positions) <= 65535 else np.uint32
    index = builder.accessor(triangles.reshape(-1).astype(idx_type), "SCALAR",
                             target=ELEMENT_ARRAY_BUFFER)
    return {"attributes": attrs, "indices": index, "mode": 4}


def _new_document(asset: Asset, local: list[np.ndarray], nrm: list[np.ndarray | None],
                  names: list[str], sparse: bool = True) -> tuple[dict, BufferBuilder]:
    """A fresh document for OBJ/PLY input: one node, one mesh, one primitive per input one."""
    doc: dict[str, Any] = {"asset": {"version": "2.0"}, "scene": 0,
                           "scenes": [{"nodes": [0]}],
                           "nodes": [{"name": asset.path.stem, "mesh": 0}],
                           "meshes": [{"name": asset.path.stem, "primitives": []}]}
    builder = BufferBuilder(doc, sparse)
    mat_ids: dict[tuple[int, bool], int] = {}
    k = len(names)
    for i, (p, d, nd) in enumerate(zip(asset.primitives, local, nrm)):
        prim = _primitive_json(builder, p.positions, p.triangles, p.uv, p.normals, p.colors,
                               f"{asset.path}: primitive {i}")
        if p.material is not None and p.material < len(asset.materials):
            key = (p.material, p.uv is not None)
            if key not in mat_ids:
                mat_ids[key] = _material_json(doc, builder, asset.materials[p.material], key[1])
            prim["material"] = mat_ids[key]
        if k:
            prim["targets"] = []
            for j in range(k):
                tgt = {"POSITION": builder.delta_accessor(d[j])}
                if nd is not None and "NORMAL" in prim["attributes"]:
                    tgt["NORMAL"] = builder.delta_accessor(nd[j])
                prim["targets"].append(tgt)
        doc["meshes"][0]["primitives"].append(prim)
    if k:
        doc["meshes"][0]["weights"] = [0.0] * k
        doc["meshes"][0]["extras"] = {"targetNames": names}
    return doc, builder


def _add_extras(doc: dict, builder: BufferBuilder, extras: Sequence[ExtraPrimitive],
                names: list[str]) -> None:
    k = len(names)
    mesh: dict[str, Any] = {"name": "+".join(e.name for e in extras), "primitives": []}
    for e in extras:
        pos = np.asarray(e.positions, np.float64)
        tri = np.asarray(e.triangles, np.int64)
        if pos.ndim != 2 or pos.shape[1] != 3 or tri.ndim != 2 or tri.shape[1] != 3:
            raise ExportError(f"extra primitive {e.name!r}: positions/triangles must be (N, 3)")
        if len(tri) and (tri.min() < 0 or tri.max() >= len(pos)):
            raise ExportError(f"extra primitive {e.name!r}: triangle index out of range")
        colors = None if e.colors is None else np.asarray(e.colors, np.float64)
        if colors is not None and colors.shape != (len(pos), 4):
            raise ExportError(f"extra primitive {e.name!r}: colors must be (N, 4)")
        prim = _primitive_json(builder, pos, tri, e.uv, e.normals, colors,
                               f"extra primitive {e.name!r}")
        base = e.base_color
        if colors is not None:  # COLOR_0 multiplies the base colour: keep only its alpha
            base = (1.0, 1.0, 1.0, float(base[3]))
        mat = Material(name=e.name, base_color=tuple(base), texture=e.texture,
                       texture_mime=e.texture_mime)
        prim["material"] = _material_json(doc, builder, mat, e.uv is not None)
        if k:
            deltas = e.deltas if e.deltas is not None else np.zeros((k, len(pos), 3))
            with_normals = "NORMAL" in prim["attributes"]
            n0 = vertex_normals(pos, tri) if with_normals else None
            prim["targets"] = []
            for j in range(k):
                tgt = {"POSITION": builder.delta_accessor(deltas[j])}
                if with_normals:
                    moved = deltas[j].any(axis=1)
                    dn = np.zeros_like(pos)
                    if moved.any():
                        dn = vertex_normals(pos + deltas[j], tri) - n0
                        dn[~moved & (np.linalg.norm(dn, axis=1) < 1e-7)] = 0.0
                    tgt["NORMAL"] = builder.delta_accessor(dn)
                prim["targets"].append(tgt)
        mesh["primitives"].append(prim)
    if k:
        mesh["weights"] = [0.0] * k
        mesh["extras"] = {"targetNames": names}
    doc.setdefault("meshes", []).append(mesh)
    doc.setdefault("nodes", []).append({"name": mesh["name"], "mesh": len(doc["meshes"]) - 1})
    node = len(doc["nodes"]) - 1
    if not doc.get("scenes"):
        roots = [i for i in range(node) if i not in
                 {c for n in doc["nodes"] for c in n.get("children", [])}]
        doc["scenes"] = [{"nodes": roots}]
        doc["scene"] = 0
    doc["scenes"][doc.get("scene", 0)].setdefault("nodes", []).append(node)
