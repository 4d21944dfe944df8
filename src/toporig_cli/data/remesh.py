"""Topology-diverse remeshing with pymeshlab (isotropic, quadric decimation, subdivision, mixed
density) plus random quad-to-triangle splits. N input vertices, M output vertices.

All operations keep the surface where it was (isotropic remeshing reprojects onto the input,
decimation uses quadrics), except Loop subdivision, which smooths: the transfer step uses
Gaussian interpolation where a vertex ends up off the source surface.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from toporig_cli.errors import DataError

log = logging.getLogger(__name__)

OPS = ("isotropic", "decimate", "decimate_subdiv", "mixed", "adaptive")


@dataclass
class RemeshSpec:
    """One remeshing recipe; ``target_vertices`` is approximate."""

    op: str
    target_vertices: int
    params: dict = field(default_factory=dict)

    def describe(self) -> dict:
        return {"op": self.op, "target_vertices": self.target_vertices, **self.params}


def random_remesh_spec(rng: np.random.Generator, lo: int = 3000, hi: int = 12000,
                       wide_prob: float = 0.1) -> RemeshSpec:
    """Pick an op and a vertex budget: mostly ``lo..hi`` (log-uniform), sometimes 2k-30k."""
    if rng.random() < wide_prob:
        lo, hi = 2000, 30000
    target = int(np.exp(rng.uniform(np.log(lo), np.log(hi))))
    op = str(rng.choice(OPS, p=[0.35, 0.25, 0.15, 0.15, 0.10]))
    params: dict = {}
    if op == "decimate_subdiv":
        params["subdiv"] = str(rng.choice(["midpoint", "loop"]))
    if op == "mixed":
        params["seed"] = int(rng.integers(2**31))
    return RemeshSpec(op=op, target_vertices=target, params=params)


def _surface_area(v: np.ndarray, f: np.ndarray) -> float:
    return float(0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]],
                                               v[f[:, 2]] - v[f[:, 0]]), axis=1).sum())


def _clean(ms) -> None:
    ms.meshing_remove_duplicate_vertices()
    ms.meshing_remove_null_faces()
    ms.meshing_remove_unreferenced_vertices()


def remesh(vertices: np.ndarray, faces: np.ndarray, spec: RemeshSpec) -> tuple[np.ndarray,
                                                                               np.ndarray]:
    """Remesh (N, 3) float64 / (F, 3) int triangles by ``spec``.

    Returns (M, 3) float64 vertices and (G, 3) int64 triangles.
    """
    import pymeshlab as pm

    v = np.ascontiguousarray(vertices, np.float64)
    f = np.ascontiguousarray(faces, np.int32)
    ms = pm.MeshSet()
    ms.add_mesh(pm.Mesh(vertex_matrix=v, face_matrix=f))
    area = _surface_area(v, faces)
    target = max(int(spec.target_vertices), 200)
    try:
        if spec.op in ("isotropic", "adaptive"):
            length = float(np.sqrt(area / (0.866 * target)))
            ms.meshing_isotropic_explicit_remeshing(
                iterations=3, adaptive=spec.op == "adaptive", targetlen=pm.PureValue(length),
                featuredeg=40.0, checksurfdist=False)  # the distance check is 10x slower
        elif spec.op == "decimate":
            ms.meshing_decimation_quadric_edge_collapse(
                targetfacenum=2 * target, preservenormal=True, preservetopology=False,
                optimalplacement=True, planarquadric=True, qualitythr=0.3)
        elif spec.op == "decimate_subdiv":
            ms.meshing_decimation_quadric_edge_collapse(
                targetfacenum=max(target // 2, 200), preservenormal=True, planarquadric=True)
            _clean(ms)
            ms.meshing_repair_non_manifold_edges()  # subdivision needs a 2-manifold mesh
            ms.meshing_repair_non_manifold_vertices()
            _clean(ms)
            try:
                if spec.params.get("subdiv") == "loop":
                    ms.meshing_surface_subdivision_loop(iterations=1,
                                                        threshold=pm.PureValue(0.0))
                else:
                    ms.meshing_surface_subdivision_midpoint(iterations=1,
                                                            threshold=pm.PureValue(0.0))
            except pm.PyMeshLabException as exc:
                log.info("subdivision skipped: %s", exc)
                spec.params["subdiv_skipped"] = True
        elif spec.op == "mixed":
            # coarse everywhere, then one midpoint subdivision inside a random ball: mixed
            # density. (Quality-weighted decimation is avoided: it leaves pymeshlab state behind
            # that corrupts later decimations in the same process.)
            rng = np.random.default_rng(spec.params.get("seed", 0))
            center = v[rng.integers(len(v))]
            radius = float(rng.uniform(0.25, 0.5)) * float(np.ptp(v, axis=0).max())
            ms.meshing_decimation_quadric_edge_collapse(
                targetfacenum=max(int(1.2 * target), 200), preservenormal=True,
                planarquadric=True)
            _clean(ms)
            ms.meshing_repair_non_manifold_edges()
            ms.meshing_repair_non_manifold_vertices()
            _clean(ms)
            cx, cy, cz = (float(c) for c in center)
            ms.compute_selection_by_condition_per_vertex(
                condselect=f"((x-({cx}))^2+(y-({cy}))^2+(z-({cz}))^2) < {radius * radius}")
            ms.compute_selection_transfer_vertex_to_face(inclusive=False)
            try:
                ms.meshing_surface_subdivision_midpoint(iterations=1, selected=True,
                                                        threshold=pm.PureValue(0.0))
            except pm.PyMeshLabException as exc:
                log.info("mixed-density subdivision skipped: %s", exc)
                spec.params["subdiv_skipped"] = True
        else:
            raise DataError(f"unknown remesh op {spec.op!r}")
        _clean(ms)
    except pm.PyMeshLabException as exc:
        raise DataError(f"pymeshlab {spec.op} failed: {exc}") from None
    out = ms.current_mesh()
    nv = out.vertex_matrix().astype(np.float64)
    nf = out.face_matrix().astype(np.int64)
    if len(nf) == 0:
        raise DataError(f"pymeshlab {spec.op} produced an empty mesh")
    return nv, nf
