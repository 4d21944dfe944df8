"""Training meshes in memory: one built sample (``toporig data build``) prepared for the network."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from toporig_cli.controls import ICT_NAMES
from toporig_cli.eval.metrics import mm_scale
from toporig_cli.features.landmark_features import FOURIER_BANDS, vertex_features
from toporig_cli.features.geometry import vertex_normals
from toporig_cli.model.inputs import MeshInputs, mesh_inputs


@dataclass
class TrainingMesh:
    """A sample's network inputs plus its targets in normalized canonical units.

    Attributes:
        inputs: MeshInputs of the neutral (features recomputed per step for landmark dropout).
        targets: (K, V, 3) float16 normalized target displacements for ``controls``.
        controls: (K,) int64 ICT control index (AU) of each target row.
        supervised: (K,) bool, False for controls dropped from this sample's stream.
        faces: (F, 3) int64; landmark_vertices: (L',) int64 nearest vertex of each found landmark.
        stream: "ict" or "transfer"; identity: identity id; mm: mm per normalized unit.
    """

    inputs: MeshInputs
    targets: np.ndarray
    controls: np.ndarray
    supervised: np.ndarray
    faces: np.ndarray
    landmark_vertices: np.ndarray
    stream: str
    identity: int
    mm: float
    name: str

    @property
    def num_vertices(self) -> int:
        return len(self.inputs.normalized)

    def features(self, landmarks: np.ndarray | None, fourier: bool = True) -> torch.Tensor:
        """(V, 58) features with the given (possibly dropped-out) normalized landmarks."""
        x = self.inputs.normalized
        z = vertex_features(x, vertex_normals(x, self.faces), landmarks)
        if not fourier:
            z[:, -6 * FOURIER_BANDS:] = 0.0
        return torch.from_numpy(z)


def load_training_mesh(path: Path, control_names: list[str], stream: str, identity: int,
                       name: str, use_landmarks: bool = True) -> TrainingMesh:
    """Read one ``samples/*.npz`` (no pickle) and normalize it like inference does."""
    with np.load(path, allow_pickle=False) as npz:
        data = {k: npz[k] for k in npz.files}
    vertices = data["vertices"].astype(np.float64)
    faces = data["faces"].astype(np.int64)
    landmarks = data["landmarks"].astype(np.float64) if use_landmarks else None
    inputs = mesh_inputs(vertices, faces, landmarks, data["up"], data["forward"])
    targets = inputs.to_normalized(data["deltas"].astype(np.float32)).astype(np.float16)
    lface, lbary = data["landmark_face"], data["landmark_bary"]
    found = lface >= 0
    lvert = faces[lface[found], np.argmax(lbary[found], axis=1)]
    return TrainingMesh(
        inputs=inputs, targets=targets,
        controls=np.array([ICT_NAMES.index(n) for n in control_names], np.int64),
        supervised=data["control_mask"].astype(bool), faces=faces,
        landmark_vertices=np.unique(lvert).astype(np.int64), stream=stream, identity=identity,
        mm=mm_scale(float(data["head_height"])) * inputs.scale, name=name)
