"""The internal asset model: what every reader produces and every writer consumes.

Dimension letters: N vertices of one primitive, F triangles, V welded vertices, K targets.
A reader never reorders, merges or drops vertices: ``Primitive.positions`` is in file order.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


@dataclass
class Material:
    """A material as far as rendering previews and rebuilding OBJ/PLY output need it."""

    name: str
    base_color: tuple[float, float, float, float] = (0.8, 0.8, 0.8, 1.0)
    texture: bytes | None = None  # encoded image bytes (PNG/JPEG) of the base-color texture
    texture_mime: str | None = None
    texture_name: str | None = None  # file name the texture had in the source, if any


@dataclass
class Primitive:
    """One drawable piece of the input.

    Attributes:
        positions: (N, 3) float64, in the primitive's local frame, file order.
        triangles: (F, 3) int64 indices into ``positions``. OBJ/PLY polygons are fan-triangulated
            in file order (v0, vi, vi+1), deterministically.
        uv: (N, 2) float64 or None, as stored (glTF convention: v down; OBJ readers flip v).
        normals: (N, 3) float64 or None.
        colors: (N, 4) float64 in [0, 1] or None.
        world: (4, 4) float64, the node's world transform (identity for OBJ/PLY).
        material: index into ``Asset.materials`` or None.
        name: a human-readable name (OBJ group/object, glTF mesh name).
        mesh_index, primitive_index: where this primitive lives in a glTF document.
        source_index: (N,) int64 or None, the file's own vertex id of each vertex (OBJ ``v``
            index, since OBJ corners with different ``vt`` become different glTF vertices).
    """

    positions: np.ndarray
    triangles: np.ndarray
    uv: np.ndarray | None = None
    normals: np.ndarray | None = None
    colors: np.ndarray | None = None
    world: np.ndarray = field(default_factory=lambda: np.eye(4))
    material: int | None = None
    name: str = ""
    mesh_index: int | None = None
    primitive_index: int | None = None
    source_index: np.ndarray | None = None

    def world_positions(self) -> np.ndarray:
        """(N, 3) float64 positions in world space."""
        return self.positions @ self.world[:3, :3].T + self.world[:3, 3]


@dataclass
class Asset:
    """A loaded head: its primitives plus whatever the writer needs to reproduce the file.

    ``document`` is the parsed glTF (``pygltflib.GLTF2``) for glTF/GLB input, so the writer can
    add targets to the input document itself; it is None for OBJ/PLY.
    """

    path: Path
    format: str  # "obj", "ply", "gltf" or "glb"
    primitives: list[Primitive]
    materials: list[Material] = field(default_factory=list)
    document: Any = None
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def num_vertices(self) -> int:
        return sum(len(p.positions) for p in self.primitives)

    @property
    def num_triangles(self) -> int:
        return sum(len(p.triangles) for p in self.primitives)
