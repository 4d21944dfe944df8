"""Coarse copies of a built data set, so training on a 2-core CPU sees many AU queries a step.

Each sample is decimated with pymeshlab's vertex clustering (fast: about 0.2 s a head, where
quadric decimation takes seconds) to roughly a random vertex budget, and its displacement fields
are carried to the coarse vertices by normal-compatible closest-point barycentric interpolation
on the original surface; landmark anchors are re-found by closest point. Heads, units, poses,
splits and supervision masks are unchanged.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import numpy as np

from toporig_cli.prior.surface import closest_on_surface
from toporig_cli.data.dataset import check_sample, save_sample
from toporig_cli.data.sample_landmarks import closest_anchor
from toporig_cli.data.dataset import DataDir
from toporig_cli.core.geometry import vertex_normals


def cluster_decimate(vertices: np.ndarray, faces: np.ndarray,
                     target_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertex-clustering decimation to about ``target_vertices``: (M, 3) float64, (G, 3) int64."""
    import pymeshlab as pm

    area = 0.5 * np.linalg.norm(np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]],
                                         vertices[faces[:, 2]] - vertices[faces[:, 0]]), axis=1).sum()
    diag = float(np.linalg.norm(np.ptp(vertices, axis=0)))
    cell = np.sqrt(area / target_vertices)
    ms = pm.MeshSet()
    ms.add_mesh(pm.Mesh(vertex_matrix=vertices, face_matrix=faces.astype(np.int32)))
    ms.meshing_decimation_clustering(threshold=pm.PercentageValue(100 * cell / diag))
    ms.meshing_remove_null_faces()
    ms.meshing_remove_unreferenced_vertices()
    m = ms.current_mesh()
    return m.vertex_matrix().astype(np.float64), m.face_matrix().astype(np.int64)


def coarsen_arrays(arrays: dict[str, np.ndarray], target_vertices: int) -> dict[str, np.ndarray]:
    """A coarse version of one sample's arrays (same keys, fewer vertices)."""
    v = arrays["vertices"].astype(np.float64)
    f = arrays["faces"].astype(np.int64)
    if len(v) <= target_vertices * 1.2:
        return arrays
    cv, cf = cluster_decimate(v, f, target_vertices)
    face, bary, _, _ = closest_on_surface(v, f, cv, vertex_normals(cv, cf))
    corners = f[face]  # (M, 3)
    deltas = np.einsum("kmci,mc->kmi", arrays["deltas"][:, corners].astype(np.float32), bary)
    eye = arrays["eye_mask"][corners[np.arange(len(cv)), np.argmax(bary, axis=1)]]
    lface, lbary, _ = closest_anchor(cv, cf, arrays["landmarks"].astype(np.float64))
    out = dict(arrays)
    out.update(vertices=cv.astype(np.float32), faces=cf.astype(np.int32),
               deltas=deltas.astype(np.float16), eye_mask=eye.astype(bool),
               landmark_face=lface.astype(np.int32), landmark_bary=lbary.astype(np.float32))
    return out


def coarsen_dataset(src: Path, dst: Path, lo: int = 2000, hi: int = 5000, seed: int = 0,
                    on_progress: Callable[[int, int], None] | None = None) -> dict:
    """Write a coarse copy of the data set ``src`` to ``dst`` (resumable); returns its manifest."""
    data = DataDir(src)
    rng = np.random.default_rng(seed)
    (dst / "samples").mkdir(parents=True, exist_ok=True)
    records = []
    for i, rec in enumerate(data.records):
        target = int(np.exp(rng.uniform(np.log(lo), np.log(hi))))
        out = dst / rec["file"]
        if not out.exists():
            with np.load(src / rec["file"], allow_pickle=False) as npz:
                arrays = coarsen_arrays({k: npz[k] for k in npz.files}, target)
            check_sample(arrays, str(out))
            save_sample(out, arrays)
        with np.load(out, allow_pickle=False) as npz:
            records.append({**rec, "num_vertices": int(len(npz["vertices"]))})
        if on_progress:
            on_progress(i + 1, len(data.records))
    manifest = {**data.manifest, "samples": records,
                "settings": {**data.manifest.get("settings", {}),
                             "coarsened": {"from": str(src), "lo": lo, "hi": hi, "seed": seed}}}
    (dst / "manifest.json").write_text(json.dumps(manifest, indent=1))
    return manifest
