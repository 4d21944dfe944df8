"""The welded world-space view of an asset, on which geometry and prediction run.

Split copies of a vertex (UV seams, normal creases, primitive borders) are merged by position
within a tolerance relative to the mesh size. A value computed per welded vertex scatters to
every copy identically, so seams never crack.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from toporig_cli.core.asset import Asset

WELD_TOLERANCE = 1e-6
"""Default merge distance, as a fraction of the bounding-box diagonal."""


@dataclass
class WeldedMesh:
    """Welded triangles in world space with maps back to every primitive.

    Attributes:
        vertices: (V, 3) float64 world positions.
        faces: (F, 3) int64, all primitives' triangles, degenerate (collapsed) ones dropped.
        face_primitive: (F,) int64, the primitive each face came from.
        corner_maps: per primitive, (N_p,) int64 welded index of each of its vertices.
        components: (V,) int64 connected-component label of each welded vertex.
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_primitive: np.ndarray
    corner_maps: list[np.ndarray]
    components: np.ndarray

    @property
    def num_components(self) -> int:
        return int(self.components.max()) + 1 if len(self.components) else 0

    def scatter(self, values: np.ndarray) -> list[np.ndarray]:
        """Copy per-welded-vertex values (..., V, C) to every primitive: list of (..., N_p, C)."""
        return [np.take(values, m, axis=-2) for m in self.corner_maps]


def weld(asset: Asset, tolerance: float = WELD_TOLERANCE) -> WeldedMesh:
    """Merge all primitives' world-space vertices closer than ``tolerance`` x bbox diagonal."""
    world = [p.world_positions() for p in asset.primitives]
    points = np.concatenate(world, axis=0) if world else np.zeros((0, 3))
    offsets = np.cumsum([0] + [len(w) for w in world])
    labels = merge_coincident(points, tolerance)
    _, first, welded_of = np.unique(labels, return_index=True, return_inverse=True)
    vertices = points[first]
    faces = np.concatenate(
        [p.triangles + offsets[i] for i, p in enumerate(asset.primitives)], axis=0
    ) if asset.primitives else np.zeros((0, 3), np.int64)
    face_primitive = np.repeat(np.arange(len(asset.primitives)),
                               [len(p.triangles) for p in asset.primitives])
    faces = welded_of[faces]
    keep = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    faces, face_primitive = faces[keep], face_primitive[keep]
    corner_maps = [welded_of[offsets[i]:offsets[i + 1]] for i in range(len(asset.primitives))]
    return WeldedMesh(vertices=vertices, faces=faces.astype(np.int64),
                      face_primitive=face_primitive.astype(np.int64), corner_maps=corner_maps,
                      components=face_components(len(vertices), faces))


def merge_coincident(points: np.ndarray, tolerance: float = WELD_TOLERANCE) -> np.ndarray:
    """(N,) label per point; points within ``tolerance`` x bbox diagonal share a label."""
    if len(points) == 0:
        return np.zeros(0, np.int64)
    diag = float(np.linalg.norm(points.max(0) - points.min(0))) or 1.0
    pairs = cKDTree(points).query_pairs(tolerance * diag, output_type="ndarray")
    graph = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])),
                          shape=(len(points), len(points)))
    return connected_components(graph, directed=False)[1].astype(np.int64)


def face_components(num_vertices: int, faces: np.ndarray) -> np.ndarray:
    """(V,) connected-component label of each vertex over the face graph."""
    rows = np.concatenate([faces[:, 0], faces[:, 1], faces[:, 2]])
    cols = np.concatenate([faces[:, 1], faces[:, 2], faces[:, 0]])
    graph = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(num_vertices, num_vertices))
    return connected_components(graph, directed=False)[1].astype(np.int64)
