"""What a rig is: named world-space morph targets per welded vertex, plus the parts it adds.

Dimension letters: K targets, V welded vertices, N vertices of one added part, F its triangles.

``ExtraPrimitive`` is the one definition of an added part (inserted eyeball, sclera backing,
inner mouth pieces), used by ``rig.eyes``, ``rig.procedural_mouth`` and ``export.gltf``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from toporig_cli.core.asset import Material, Primitive


@dataclass
class ExtraPrimitive:
    """One added part, in world space, written as its own primitive (never merged into the face).

    Attributes:
        name: unique part name ("teeth_upper", "eyeball_L", ...); mesh/primitive name on export.
        positions: (N, 3) float64 world positions.
        triangles: (F, 3) int64, counter-clockwise seen from outside.
        role: "eyeball", "sclera_backing", "mouth_bag", "gums_upper", "gums_lower",
            "teeth_upper", "teeth_lower", "tongue" (or "extra").
        normals: (N, 3) float64 unit vertex normals, or None.
        colors: (N, 4) float64 RGBA in [0, 1], or None (written as COLOR_0).
        material: the part's material, or None (then ``color`` is the base colour).
        jaw_weight: (N,) float64 in [0, 1]: 0 fixed to the upper face, 1 follows the lower jaw
            rigidly, in between blends (the mouth bag's walls).
        side: "left"/"right" for eye parts, None otherwise.
        deltas: (K, N, 3) float world-space deltas for the rig's K targets, or None (static).
        uv: (N, 2) float (glTF convention, v down) or None.
        color: RGBA base colour used when ``material`` is None.
        texture, texture_mime: optional encoded PNG/JPEG base-colour texture (needs ``uv``).
    """

    name: str
    positions: np.ndarray
    triangles: np.ndarray
    role: str = "extra"
    normals: np.ndarray | None = None
    colors: np.ndarray | None = None
    material: Material | None = None
    jaw_weight: np.ndarray = field(default_factory=lambda: np.zeros(0))
    side: str | None = None
    deltas: np.ndarray | None = None
    uv: np.ndarray | None = None
    color: tuple[float, float, float, float] = (0.8, 0.8, 0.8, 1.0)
    texture: bytes | None = None
    texture_mime: str | None = None

    def __post_init__(self) -> None:
        if len(self.jaw_weight) != len(self.positions):
            self.jaw_weight = np.zeros(len(self.positions))

    @property
    def base_color(self) -> tuple[float, float, float, float]:
        """The material's base colour, else ``color``."""
        return tuple(self.material.base_color) if self.material is not None else tuple(self.color)

    def to_primitive(self, material_index: int | None = None) -> Primitive:
        """This part as an asset ``Primitive`` (identity world transform)."""
        return Primitive(positions=self.positions.copy(), triangles=self.triangles.copy(),
                         normals=None if self.normals is None else self.normals.copy(),
                         colors=None if self.colors is None else self.colors.copy(),
                         uv=None if self.uv is None else self.uv.copy(),
                         material=material_index, name=self.name)


@dataclass
class RigResult:
    """A rig of one asset.

    Attributes:
        names: (K,) target names in output order (ICT or ARKit spelling).
        controls: (K,) the ICT control of each target (ARKit sums name their first source;
            "tongueOut" for the tongue target).
        deltas: (K, V, 3) float32 world-space deltas per welded vertex of the input.
        extras: added parts, each with ``deltas`` (K, N, 3) set.
        eye_vertices: (n,) int64 welded ids of the input's own eye geometry (rigid).
        oral_vertices: (m,) int64 welded ids of the input's own oral geometry (jaw-coupled).
        jaw_rotations, jaw_translations: (K, 3, 3), (K, 3) lower-jaw rigid motion per target.
        timings: {stage: seconds}.
        info: JSON-able notes (eyes found or inserted, mouth kept/inserted, landmarks source).
        welded: the ``core.weld.WeldedMesh`` the deltas index (``welded.scatter`` maps them to
            the input's primitives).
        landmarks: the ``landmarks.schema.LandmarkSet`` used (anchors on ``welded.faces``).
    """

    names: tuple[str, ...]
    controls: tuple[str, ...]
    deltas: np.ndarray
    extras: list[ExtraPrimitive]
    eye_vertices: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    oral_vertices: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    jaw_rotations: np.ndarray | None = None
    jaw_translations: np.ndarray | None = None
    timings: dict[str, float] = field(default_factory=dict)
    info: dict = field(default_factory=dict)
    welded: Any = None
    landmarks: Any = None

    @property
    def num_targets(self) -> int:
        return len(self.names)

    def target(self, name: str) -> np.ndarray:
        """(V, 3) deltas of one target by its output name."""
        return self.deltas[self.names.index(name)]
