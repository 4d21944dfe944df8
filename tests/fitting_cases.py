"""Helpers for fitting tests and benchmarks: a test-local ICT reader (used only until
``toporig_cli.data.ict.load_ict`` lands) and known-answer remeshed-identity cases.

Reads ``v`` lines in file order (never re-indexed) and fan-triangulates ``f`` lines.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from toporig_cli import controls


def _read_v(path: Path) -> np.ndarray:
    """(V, 3) float64 ``v`` rows of an OBJ, in file order."""
    rows = [ln[2:] for ln in path.read_text().splitlines() if ln.startswith("v ")]
    return np.array(" ".join(rows).split(), dtype=np.float64).reshape(-1, 3)


def _read_tris(path: Path) -> np.ndarray:
    tris = []
    for ln in path.read_text().splitlines():
        if ln.startswith("f "):
            idx = [int(t.split("/")[0]) - 1 for t in ln.split()[1:]]
            tris.extend((idx[0], idx[i], idx[i + 1]) for i in range(1, len(idx) - 1))
    return np.asarray(tris, dtype=np.int64)


@dataclass
class FallbackICT:
    neutral: np.ndarray
    triangles: np.ndarray
    expressions: np.ndarray
    identity_modes: np.ndarray
    landmarks68: np.ndarray
    ranges: dict = field(default_factory=dict)
    expression_names: tuple = controls.ICT_NAMES


def load_ict_fallback(folder: Path, names: tuple[str, ...] = controls.ICT_NAMES,
                      identities: int = 100) -> FallbackICT:
    folder = Path(folder)
    neutral = _read_v(folder / "generic_neutral_mesh.obj")
    tris = _read_tris(folder / "generic_neutral_mesh.obj")
    expr = np.zeros((len(controls.ICT_NAMES), len(neutral), 3), np.float32)
    for n in names:
        expr[controls.ICT_NAMES.index(n)] = _read_v(folder / f"{n}.obj") - neutral
    ids = np.stack([_read_v(folder / f"identity{i:03d}.obj") - neutral
                    for i in range(identities)]).astype(np.float32) if identities else \
        np.zeros((0, len(neutral), 3), np.float32)
    lm = np.asarray(json.loads((folder / "vertex_indices.json").read_text())
                    ["idx_to_landmark_verts"], np.int64)
    ranges = {"face": (0, 9408), "head_neck": (9409, 11247)}
    return FallbackICT(neutral, tris, expr, ids, lm, ranges)


def get_ict(folder: Path, names: tuple[str, ...] = controls.ICT_NAMES, identities: int = 100):
    """``load_ict`` when it exists, else the fallback."""
    try:
        from toporig_cli.data.ict import load_ict  # type: ignore[attr-defined]
    except ImportError:
        return load_ict_fallback(folder, names, identities)
    return load_ict(folder)


# ---------------------------------------------------------------------------------------------
# Known-answer cases: a remeshed ICT identity in a random frame, and its exact deltas.
# ---------------------------------------------------------------------------------------------

REGION_END = 11247


def region_mesh(ict, coeffs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Face+head region of neutral + coeffs @ identity_modes: (R, 3) cm vertices, (T, 3) tris."""
    v = np.asarray(ict.neutral, np.float64) + np.tensordot(
        coeffs, np.asarray(ict.identity_modes[: len(coeffs)], np.float64), axes=1)
    tris = np.asarray(ict.triangles, np.int64)
    tri = tris[(tris <= REGION_END).all(1)]
    return v[: REGION_END + 1], tri


def remesh(v: np.ndarray, f: np.ndarray, edge_cm: float, iterations: int = 6):
    """pymeshlab isotropic remesh at target edge length ``edge_cm``: (V', 3), (F', 3)."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(v, f))
    ms.meshing_isotropic_explicit_remeshing(targetlen=pymeshlab.PureValue(edge_cm),
                                            iterations=iterations)
    m = ms.current_mesh()
    return np.asarray(m.vertex_matrix(), np.float64), np.asarray(m.face_matrix(), np.int64)


def reference_deltas(src_v: np.ndarray, src_f: np.ndarray, deltas: np.ndarray,
                     query: np.ndarray) -> np.ndarray:
    """ICT ``deltas`` (K, R, 3) evaluated at ``query`` (Q, 3) by closest-point barycentric
    interpolation on the source triangles: (K, Q, 3)."""
    import trimesh

    mesh = trimesh.Trimesh(src_v, src_f, process=False)
    closest, _, fid = trimesh.proximity.closest_point(mesh, query)
    bary = trimesh.triangles.points_to_barycentric(mesh.triangles[fid], closest)
    return np.einsum("kqjc,qj->kqc", deltas[:, src_f[fid], :], bary)


def random_similarity(rng: np.random.Generator):
    from scipy.spatial.transform import Rotation

    from toporig_cli.data.fitting import Similarity

    rot = Rotation.from_rotvec(rng.normal(size=3) * 0.6).as_matrix()
    return Similarity(float(rng.uniform(0.005, 30.0)), rot, rng.normal(size=3) * 50)


def score(pred: np.ndarray, ref: np.ndarray, to_mm: float, thresh_mm: float = 0.01) -> dict:
    """Per-control MAE/Q95 (mm) of ``pred`` vs ``ref`` (K, V, 3), on vertices whose reference
    displacement exceeds ``thresh_mm``; same for the zero-displacement baseline."""
    err = np.linalg.norm(pred - ref, axis=-1) * to_mm
    mag = np.linalg.norm(ref, axis=-1) * to_mm
    mae, q95, zmae, zq95 = [], [], [], []
    for k in range(len(ref)):
        m = mag[k] > thresh_mm
        if not m.any():
            mae.append(np.nan); q95.append(np.nan); zmae.append(np.nan); zq95.append(np.nan)
            continue
        mae.append(err[k, m].mean()); q95.append(np.percentile(err[k, m], 95))
        zmae.append(mag[k, m].mean()); zq95.append(np.percentile(mag[k, m], 95))
    return {"mae": np.array(mae), "q95": np.array(q95), "zero_mae": np.array(zmae),
            "zero_q95": np.array(zq95)}
