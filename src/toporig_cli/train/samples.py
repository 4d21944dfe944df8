"""Training meshes in memory: one built sample (``toporig data build``) prepared for the network."""

from __future__ import annotations

from dataclasses import dataclass
import numpy as np
import torch

from toporig_cli.controls import ICT_NAMES
from toporig_cli.data.dataset import Sample
from toporig_cli.features.landmark_features import FOURIER_BANDS, vertex_features
from toporig_cli.core.geometry import vertex_normals
from toporig_cli.landmarks.schema import LID_PAIRS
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
        lid_vertices: (10, 2) int64 nearest non-eyeball vertex of each (upper, lower) eyelid
        landmark pair (right eye's 5, then the left's), -1 where a landmark is missing.
        stream: "ict" or "transfer"; identity: identity id; mm: mm per normalized unit.
        prior: (K, V, 3 + C) float16 corrective-network prior channels of every target row
        (``model.inputs.prior_channels``: the correspondence prior from the sample's own
        detected landmarks plus the bundled correction, ``model.correction.corrected_deltas``,
        as ``toporig rig`` computes it), or None for the paper's network.
    """

    inputs: MeshInputs
    targets: np.ndarray
    controls: np.ndarray
    supervised: np.ndarray
    faces: np.ndarray
    landmark_vertices: np.ndarray
    lid_vertices: np.ndarray
    stream: str
    identity: int
    mm: float
    name: str
    prior: np.ndarray | None = None

    @property
    def num_vertices(self) -> int:
        return len(self.inputs.normalized)

    def prior_input(self, rows: np.ndarray, device: str = "cpu") -> torch.Tensor | None:
        """(B, V, 3 + C) float32 prior channels of target rows ``rows`` (None: no prior)."""
        if self.prior is None:
            return None
        return torch.from_numpy(self.prior[rows].astype(np.float32)).to(device)

    def prior_rows(self, rows: np.ndarray) -> np.ndarray:
        """(B, V, 3) normalized prior deltas of ``rows`` (the step-0 prediction)."""
        from toporig_cli.model.network import PRIOR_DELTA_SCALE

        return self.prior[rows, :, :3].astype(np.float64) / PRIOR_DELTA_SCALE

    def features(self, landmarks: np.ndarray | None, fourier: bool = True) -> torch.Tensor:
        """(V, 58) features with the given (possibly dropped-out) normalized landmarks."""
        x = self.inputs.normalized
        z = vertex_features(x, vertex_normals(x, self.faces), landmarks)
        if not fourier:
            z[:, -6 * FOURIER_BANDS:] = 0.0
        return torch.from_numpy(z)


def lid_vertices(sample: Sample) -> np.ndarray:
    """(10, 2) nearest skin (non-eyeball) vertex of each paired eyelid landmark, -1 if missing."""
    from scipy.spatial import cKDTree

    ids = np.array([pair for side in ("right", "left") for pair in LID_PAIRS[side]])
    skin = np.flatnonzero(~sample.eye_mask)
    points = sample.landmarks[ids.reshape(-1)]
    ok = np.isfinite(points).all(axis=1)
    out = np.full(len(points), -1, np.int64)
    if ok.any() and len(skin):
        out[ok] = skin[cKDTree(sample.vertices[skin]).query(points[ok])[1]]
    return out.reshape(-1, 2)


def training_mesh(sample: Sample, control_names: tuple[str, ...],
                  use_landmarks: bool = True, prior: bool = False) -> TrainingMesh:
    """Normalize one built sample exactly as inference normalizes a head; with ``prior`` also
    compute its correspondence prior (bundled template, the sample's detected landmarks)."""
    faces = sample.faces.astype(np.int64)
    landmarks = sample.landmarks.astype(np.float64) if use_landmarks else None
    inputs = mesh_inputs(sample.vertices.astype(np.float64), faces, landmarks, sample.up,
                         sample.forward)
    targets = inputs.to_normalized(sample.deltas.astype(np.float32)).astype(np.float16)
    found = sample.landmark_face >= 0
    lvert = faces[sample.landmark_face[found], np.argmax(sample.landmark_bary[found], axis=1)]
    return TrainingMesh(lid_vertices=lid_vertices(sample),
        inputs=inputs, targets=targets,
        controls=np.array([ICT_NAMES.index(n) for n in control_names], np.int64),
        supervised=sample.control_mask, faces=faces,
        landmark_vertices=np.unique(lvert).astype(np.int64), stream=sample.stream,
        identity=sample.identity, mm=sample.mm_scale * inputs.scale, name=sample.id,
        prior=_prior_channels(sample, inputs, faces, control_names) if prior else None)


def _prior_channels(sample: Sample, inputs: MeshInputs, faces: np.ndarray,
                    control_names: tuple[str, ...]) -> np.ndarray:
    from toporig_cli.model.correction import corrected_deltas
    from toporig_cli.model.inputs import prior_channels
    from toporig_cli.prior.expressions import transfer_expressions
    from toporig_cli.prior.refine import refine_points

    vertices = sample.vertices.astype(np.float64)
    p = transfer_expressions(vertices, faces, refine_points(vertices, faces, sample.landmarks)[0],
                             tuple(control_names))
    return prior_channels(inputs, corrected_deltas(p), p.confidence).numpy().astype(np.float16)
