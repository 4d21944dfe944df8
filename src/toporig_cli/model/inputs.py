"""Turn a welded mesh and its landmarks into the network's tensors.

The network sees the head in its canonical frame (x = up x forward, y = up, z = forward,
the ICT FaceKit frame), centred and scaled as in §3.2. Predictions map back with ``to_world``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from toporig_cli.core.geometry import (mean_adjacency, normalize_positions, unique_edges,
                                           vertex_normals)
from toporig_cli.features.landmark_features import vertex_features


def head_frame(up: np.ndarray, forward: np.ndarray) -> np.ndarray:
    """(3, 3) rotation whose rows are the canonical axes (right, up, forward) in world
    coordinates; ``canonical = world @ R.T``. ``forward`` is orthogonalized against ``up``."""
    u = np.asarray(up, np.float64) / np.linalg.norm(up)
    f = np.asarray(forward, np.float64) - np.dot(forward, u) * u
    f /= np.linalg.norm(f)
    return np.stack([np.cross(u, f), u, f])


@dataclass
class MeshInputs:
    """Network inputs of one mesh.

    Attributes:
        z: (V, 58) float32 features.
        adjacency: sparse (V, V) row-normalized one-ring mean with self-loops.
        normalized: (V, 3) canonical, centred, scaled positions.
        landmarks: (L, 3) landmarks in the same normalized frame (NaN where missing) or None.
        edges: (E, 2) int64.
        frame: (3, 3) world -> canonical rotation; scale: world units per normalized unit.
    """

    z: torch.Tensor
    adjacency: torch.Tensor
    normalized: np.ndarray
    landmarks: np.ndarray | None
    edges: np.ndarray
    frame: np.ndarray
    scale: float

    def to_world(self, deltas: np.ndarray) -> np.ndarray:
        """Normalized canonical displacements (..., V, 3) -> world displacements."""
        return (deltas @ self.frame) * self.scale

    def to_normalized(self, deltas: np.ndarray) -> np.ndarray:
        """World displacements (..., V, 3) -> normalized canonical displacements."""
        return (deltas @ self.frame.T) / self.scale


def sparse_tensor(matrix) -> torch.Tensor:
    """scipy sparse -> coalesced torch sparse COO float32."""
    coo = matrix.tocoo()
    idx = torch.from_numpy(np.vstack([coo.row, coo.col]).astype(np.int64))
    return torch.sparse_coo_tensor(idx, torch.from_numpy(coo.data.astype(np.float32)), coo.shape,
                                   check_invariants=False).coalesce()


def mesh_inputs(vertices: np.ndarray, faces: np.ndarray, landmarks: np.ndarray | None,
                up: np.ndarray = (0.0, 1.0, 0.0), forward: np.ndarray = (0.0, 0.0, 1.0)) -> MeshInputs:
    """Features for (V, 3) world vertices, (F, 3) faces, (478, 3) world landmarks (NaN ok)."""
    frame = head_frame(np.asarray(up, float), np.asarray(forward, float))
    canonical = np.asarray(vertices, np.float64) @ frame.T
    normalized, centroid, scale = normalize_positions(canonical)
    lmk = None
    if landmarks is not None:
        lmk = (np.asarray(landmarks, np.float64) @ frame.T - centroid) / scale
    edges = unique_edges(faces)
    z = vertex_features(normalized, vertex_normals(normalized, faces), lmk)
    return MeshInputs(z=torch.from_numpy(z), adjacency=sparse_tensor(mean_adjacency(len(vertices), edges)),
                      normalized=normalized, landmarks=lmk, edges=edges, frame=frame, scale=scale)


def prior_channels(inputs: MeshInputs, deltas: np.ndarray, confidence: np.ndarray
                   ) -> torch.Tensor:
    """The corrective network's prior input: world prior deltas (K, V, 3) and confidence
    (V, C) -> (K, V, 3 + C) float32 (normalized canonical deltas x ``PRIOR_DELTA_SCALE``,
    then the confidence features)."""
    from toporig_cli.model.network import PRIOR_DELTA_SCALE

    d = inputs.to_normalized(np.asarray(deltas, np.float64)) * PRIOR_DELTA_SCALE
    conf = np.broadcast_to(np.asarray(confidence, np.float64), (len(d), *confidence.shape))
    return torch.from_numpy(np.concatenate([d, conf], axis=-1).astype(np.float32))
