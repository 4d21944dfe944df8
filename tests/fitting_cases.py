"""Known-answer cases for the fitting tests and benchmark: a remeshed ICT identity in a random
frame, and the exact ICT deltas at its vertices."""

from __future__ import annotations

import numpy as np

REGION_END = 11247


EYES = (21451, 24590)


def region_mesh(ict, coeffs: np.ndarray, eyes: bool = True
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Face+head region (plus eyeballs) of neutral + coeffs @ identity_modes.

    Returns (M, 3) cm vertices, (T, 3) triangles into them, and (M,) ICT vertex ids.
    """
    v = np.asarray(ict.neutral, np.float64) + np.tensordot(
        coeffs, np.asarray(ict.identity_modes[: len(coeffs)], np.float64), axes=1)
    ids = np.arange(REGION_END + 1)
    if eyes:
        ids = np.concatenate([ids, np.arange(EYES[0], EYES[1] + 1)])
    remap = np.full(len(v), -1)
    remap[ids] = np.arange(len(ids))
    tris = remap[np.asarray(ict.triangles, np.int64)]
    return v[ids], tris[(tris >= 0).all(1)], ids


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
                     query: np.ndarray, query_faces: np.ndarray | None = None,
                     src_part: np.ndarray | None = None) -> np.ndarray:
    """ICT ``deltas`` (K, R, 3) evaluated at ``query`` (Q, 3) by closest-point barycentric
    interpolation on the source triangles: (K, Q, 3).

    With ``query_faces`` (the query mesh's triangles) and ``src_part`` (R,) part ids, each
    connected component of the query mesh reads only the part most of its vertices are
    nearest to (a remeshed eyeball never reads the eyelid that touches it).
    """
    import trimesh

    if query_faces is not None and src_part is not None:
        from scipy.spatial import cKDTree

        from toporig_cli.prior.transfer import mesh_components

        comp = mesh_components(query_faces, len(query))
        near = src_part[cKDTree(src_v).query(query)[1]]
        votes = np.zeros((comp.max() + 1, src_part.max() + 1))
        np.add.at(votes, (comp, near), 1)
        qpart = votes.argmax(1)[comp]
        fpart = src_part[src_f[:, 0]]
        out = np.zeros((len(deltas), len(query), 3))
        for p in np.unique(qpart):
            sel = qpart == p
            out[:, sel] = reference_deltas(src_v, src_f[fpart == p], deltas, query[sel])
        return out

    mesh = trimesh.Trimesh(src_v, src_f, process=False)
    closest, _, fid = trimesh.proximity.closest_point(mesh, query)
    bary = trimesh.triangles.points_to_barycentric(mesh.triangles[fid], closest)
    return np.einsum("kqjc,qj->kqc", deltas[:, src_f[fid], :], bary)


def part_ids(ids: np.ndarray) -> np.ndarray:
    """(M,) part of each ICT vertex id in ``ids``: 0 face/head, 1 eyeballs, 2 teeth/gums."""
    return np.where(ids >= EYES[0], 1, np.where(ids > REGION_END, 2, 0))


def reference_deltas_normal(src_v: np.ndarray, src_f: np.ndarray, deltas: np.ndarray,
                            query: np.ndarray, query_normals: np.ndarray, k: int = 24
                            ) -> np.ndarray:
    """Like ``reference_deltas`` but the closest point is taken among the k triangles nearest
    (by centroid) whose normal agrees with the query's (dot > 0), so a vertex on one lip never
    reads the other lip where they touch; falls back to plain closest point. (K, Q, 3)."""
    import trimesh
    from scipy.spatial import cKDTree

    tris = src_v[src_f]
    fn = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-12)
    _, cand = cKDTree(tris.mean(1)).query(query, k=k)
    q = np.repeat(query, k, axis=0)
    cp = trimesh.triangles.closest_point(tris[cand.ravel()], q)
    d = np.linalg.norm(cp - q, axis=1).reshape(-1, k)
    ok = np.einsum("qkc,qc->qk", fn[cand], query_normals) > 0
    d = np.where(ok, d, np.inf)
    best = np.argmin(d, axis=1)
    fid = cand[np.arange(len(query)), best]
    closest = cp.reshape(-1, k, 3)[np.arange(len(query)), best]
    bary = trimesh.triangles.points_to_barycentric(tris[fid], closest)
    out = np.einsum("kqjc,qj->kqc", deltas[:, src_f[fid], :], bary)
    plain = ~np.isfinite(d[np.arange(len(query)), best])
    if plain.any():
        out[:, plain] = reference_deltas(src_v, src_f, deltas, query[plain])
    return out


def random_similarity(rng: np.random.Generator):
    from scipy.spatial.transform import Rotation

    from toporig_cli.prior.align import Similarity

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


def known_case(ict, seed: int) -> dict:
    """A remeshed random ICT identity (with eyeballs, 5 mm edges) in a random frame and its
    exact deltas of the learned controls: v (ICT-frame region), ids, rv/rf (remeshed, ICT
    frame), ref (K, V', 3), sim (ICT frame -> the case's frame), to_mm."""
    from toporig_cli import controls

    rng = np.random.default_rng(seed)
    v, f, ids = region_mesh(ict, rng.normal(size=20))
    rv, rf = remesh(v, f, 0.5, iterations=4)
    kidx = [controls.ICT_NAMES.index(n) for n in controls.LEARNED]
    ref = reference_deltas(v, f, ict.expressions[kidx][:, ids].astype(np.float64), rv, rf,
                           part_ids(ids))
    sim = random_similarity(rng)
    return dict(v=v, ids=ids, rv=rv, rf=rf, ref=ref, sim=sim, to_mm=240.0 / np.ptp(rv[:, 1]))
