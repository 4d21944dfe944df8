"""Morph targets of a rigged glTF/GLB, read back for display, plus their evaluation.

Dimension letters: N vertices of one primitive, F triangles, K targets of one mesh.

``read_morphs`` uses ``io.load_asset`` for the geometry (vertices in file order, fan-free
triangles, UVs, world transforms, materials with their texture bytes) and reads each primitive's
``targets[*].POSITION`` accessors from the input JSON (sparse and data-less accessors included).
Deltas are returned in world space (``local @ world[:3, :3].T``), like the base positions, so one
viewer frame holds every primitive. Names come from ``mesh.extras.targetNames`` (``target_<i>``
when missing). Morph evaluation is the pure function :func:`apply_morphs`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from toporig_cli.errors import InputError, MeshFormatError
from toporig_cli.io import load_asset
from toporig_cli.io.gltf import read_accessor


@dataclass
class MorphPrimitive:
    """One drawable primitive with its morph targets.

    Attributes:
        name: mesh name.
        positions: (N, 3) float32 world-space neutral positions.
        triangles: (F, 3) uint32.
        deltas: (K, N, 3) float32 world-space POSITION deltas (K may be 0).
        names: the K target names of the primitive's mesh.
        uv: (N, 2) float32 (glTF convention, v down) or None.
        texture: encoded base-color image bytes (PNG/JPEG) or None.
        texture_mime: its mime type or None.
        colors: (N, 3) uint8 vertex colors (COLOR_0) or None.
        color: RGBA base color factor.
    """

    name: str
    positions: np.ndarray
    triangles: np.ndarray
    deltas: np.ndarray
    names: tuple[str, ...]
    uv: np.ndarray | None = None
    texture: bytes | None = None
    texture_mime: str | None = None
    colors: np.ndarray | None = None
    color: tuple[float, float, float, float] = (0.8, 0.8, 0.8, 1.0)


def apply_morphs(base: np.ndarray, deltas: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Blend shapes: ``base + sum_k weights[k] * deltas[k]``.

    Args:
        base: (N, 3) float neutral positions.
        deltas: (K, N, 3) float per-target deltas.
        weights: (K,) float weights.

    Returns:
        (N, 3) in the dtype of ``base``. Only targets with a non-zero weight are touched, so a
        few moved sliders cost a few (N, 3) multiply-adds, not K of them.
    """
    w = np.asarray(weights, np.float64).reshape(-1)
    if deltas.shape[0] != len(w) or deltas.shape[1:] != base.shape:
        raise ValueError(f"deltas {deltas.shape} / weights {w.shape} do not match base "
                         f"{base.shape}")
    out = np.array(base, copy=True)
    nz = np.flatnonzero(w)
    if len(nz) == 0:
        return out
    if len(nz) <= 8:
        for k in nz:  # a loop over (few) targets, never over vertices
            out += np.asarray(w[k], out.dtype) * deltas[k]
        return out
    k, n, _ = deltas.shape
    out += (w[nz].astype(deltas.dtype) @ deltas[nz].reshape(len(nz), n * 3)).reshape(n, 3)
    return out


def displacement(deltas: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(N,) float length of the blended displacement ``|sum_k w_k d_k|`` of (K, N, 3) deltas."""
    zero = np.zeros(deltas.shape[1:], deltas.dtype)
    return np.linalg.norm(apply_morphs(zero, deltas, weights), axis=-1)


def target_names(doc: dict, mesh_index: int, count: int) -> tuple[str, ...]:
    """``mesh.extras.targetNames`` of one mesh, padded with ``target_<i>`` to ``count``."""
    mesh = doc["meshes"][mesh_index]
    extras = mesh.get("extras") if isinstance(mesh.get("extras"), dict) else {}
    names = [str(n) for n in (extras.get("targetNames") or [])][:count]
    names += [f"target_{i}" for i in range(len(names), count)]
    return tuple(names)


def read_morphs(path: str | os.PathLike) -> list[MorphPrimitive]:
    """Every primitive of a glTF/GLB with its world-space morph deltas (see the module doc).

    Raises:
        InputError: not a glTF/GLB, or unreadable (``MeshFormatError`` for corrupt files).
    """
    p = Path(path)
    if p.suffix.lower() not in (".glb", ".gltf"):
        raise InputError(f"{p}: not a .glb/.gltf file (a rigged head is glTF)")
    asset = load_asset(p)
    doc, buffers = asset.meta["gltf_json"], asset.meta["gltf_buffers"]
    out: list[MorphPrimitive] = []
    for prim in asset.primitives:
        gprim = doc["meshes"][prim.mesh_index]["primitives"][prim.primitive_index]
        targets = gprim.get("targets") or []
        n = len(prim.positions)
        lin = prim.world[:3, :3]
        deltas = np.zeros((len(targets), n, 3), np.float32)
        for k, tgt in enumerate(targets):
            if "POSITION" not in tgt:
                continue
            d = read_accessor(doc, buffers, tgt["POSITION"], p)
            if d.shape != (n, 3):
                raise MeshFormatError(f"{p}: mesh {prim.mesh_index} primitive "
                                      f"{prim.primitive_index} target {k} POSITION has shape "
                                      f"{d.shape}, expected ({n}, 3)")
            deltas[k] = d @ lin.T
        mat = asset.materials[prim.material] if prim.material is not None and \
            0 <= prim.material < len(asset.materials) else None
        out.append(MorphPrimitive(
            name=prim.name, positions=prim.world_positions().astype(np.float32),
            triangles=prim.triangles.astype(np.uint32), deltas=deltas,
            names=target_names(doc, prim.mesh_index, len(targets)),
            uv=None if prim.uv is None else prim.uv.astype(np.float32),
            texture=mat.texture if mat is not None and prim.uv is not None else None,
            texture_mime=mat.texture_mime if mat is not None else None,
            colors=None if prim.colors is None else
            np.round(255 * np.clip(prim.colors[:, :3], 0, 1)).astype(np.uint8),
            color=mat.base_color if mat is not None else (0.8, 0.8, 0.8, 1.0)))
    return out
