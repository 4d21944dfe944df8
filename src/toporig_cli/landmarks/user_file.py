"""A user's landmarks file (``toporig-landmarks/1`` or a 478 x 3 list) re-anchored onto a welded
head by closest surface point, with the head axes from the file or estimated from the points.

Dimension letters: V vertices, F faces, L = 478 landmarks.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from toporig_cli.core.weld import WeldedMesh
from toporig_cli.errors import LandmarkError
from toporig_cli.landmarks.schema import NUM_LANDMARKS, LandmarkSet, load_landmarks_file


def anchor_points(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray,
                  candidates: int = 24) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest surface point of each landmark: (L, 3) points (NaN = missing) -> face (L,) int64
    (-1 where missing), bary (L, 3), projected points (L, 3).

    Candidate faces are the ``candidates`` nearest by centroid (cKDTree); the exact closest
    point on each (``trimesh.triangles.closest_point``) decides. Vectorized over L x candidates.
    """
    import trimesh
    from scipy.spatial import cKDTree

    pts = np.asarray(points, np.float64)
    n = len(pts)
    face = np.full(n, -1, np.int64)
    bary = np.zeros((n, 3))
    out = np.full((n, 3), np.nan)
    ok = np.isfinite(pts).all(1)
    if not ok.any() or len(faces) == 0:
        return face, bary, out
    tri = vertices[faces]
    k = min(candidates, len(faces))
    _, cand = cKDTree(tri.mean(1)).query(pts[ok], k=k)
    cand = np.asarray(cand).reshape(ok.sum(), k)
    q = np.repeat(pts[ok], k, axis=0)
    closest = trimesh.triangles.closest_point(tri[cand.ravel()], q)
    dist = np.linalg.norm(closest - q, axis=1).reshape(-1, k)
    best = np.argmin(dist, axis=1)
    rows = np.arange(len(best))
    f = cand[rows, best]
    p = closest.reshape(-1, k, 3)[rows, best]
    b = trimesh.triangles.points_to_barycentric(tri[f], p)
    b = np.clip(b, 0.0, 1.0)
    b /= np.maximum(b.sum(1, keepdims=True), 1e-12)
    face[ok], bary[ok], out[ok] = f, b, np.einsum("nk,nkc->nc", b, tri[f])
    return face, bary, out


def axes_from_landmarks(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Estimate (up, forward) from MediaPipe points: up = chin (152) -> forehead (10), the
    subject's left = right-eye outer corner (33) -> left-eye outer corner (263), forward =
    left x up (so that left = up x forward)."""
    p = np.asarray(points, np.float64)
    need = [10, 152, 33, 263]
    if not np.isfinite(p[need]).all():
        raise LandmarkError("landmarks file: up/forward are not given and landmarks 10, 152, "
                            "33, 263 (forehead, chin, eye corners) are missing to estimate them")
    up = p[10] - p[152]
    up /= np.linalg.norm(up)
    left = p[263] - p[33]
    left -= (left @ up) * up
    left /= np.linalg.norm(left)
    fwd = np.cross(left, up)
    return up, fwd / np.linalg.norm(fwd)


def landmarks_from_file(path: Path, mesh: WeldedMesh, up: np.ndarray | None = None,
                        forward: np.ndarray | None = None) -> LandmarkSet:
    """A user's landmarks re-anchored onto ``mesh`` (closest surface point); axes from the
    arguments, else the JSON's ``up``/``forward``, else estimated (``axes_from_landmarks``)."""
    points, obj = load_landmarks_file(path)
    face, bary, on_surface = anchor_points(mesh.vertices, mesh.faces, points)
    if (face >= 0).sum() < 10:
        raise LandmarkError(f"{path}: fewer than 10 usable landmarks")
    diag = float(np.linalg.norm(np.ptp(mesh.vertices, axis=0)))
    off = np.linalg.norm(on_surface - points, axis=1)
    far = np.isfinite(off) & (off > 0.05 * diag)
    if far.mean() > 0.5:
        raise LandmarkError(f"{path}: most landmarks lie far from the mesh surface "
                            f"(median {np.nanmedian(off):.3g}; is it another head or unit?)")

    def vec(key: str, given: np.ndarray | None) -> np.ndarray | None:
        if given is not None:
            return np.asarray(given, np.float64)
        v = obj.get(key)
        if isinstance(v, list) and len(v) == 3 and all(isinstance(x, (int, float)) for x in v):
            a = np.asarray(v, np.float64)
            return a / np.linalg.norm(a) if np.linalg.norm(a) > 0 else None
        return None

    u, f = vec("up", up), vec("forward", forward)
    if u is None or f is None:
        eu, ef = axes_from_landmarks(on_surface)
        u = eu if u is None else u
        f = ef if f is None else f
    f = f - (f @ u) * u
    f /= np.linalg.norm(f)
    heights = mesh.vertices @ u
    conf = np.asarray(obj.get("confidence", [1.0] * NUM_LANDMARKS), np.float64)
    if conf.shape != (NUM_LANDMARKS,):
        conf = np.ones(NUM_LANDMARKS)
    return LandmarkSet(points=on_surface, face=face, bary=bary,
                       confidence=np.where(face >= 0, np.clip(conf, 0, 1), 0.0), up=u,
                       forward=f, head_height=float(np.ptp(heights)))
