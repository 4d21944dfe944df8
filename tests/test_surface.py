"""Closest-point index and edge table: the fast paths give the answers of the plain ones."""

from __future__ import annotations

import numpy as np
import trimesh

from toporig_cli.core.geometry import edge_counts, unique_edges
from toporig_cli.prior.fit import boundary_edges
from toporig_cli.prior.surface import TriangleIndex, closest_on_surface


def _sphere() -> tuple[np.ndarray, np.ndarray]:
    m = trimesh.creation.icosphere(subdivisions=3)
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)


def _brute_distance(v: np.ndarray, f: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Distance of each query to the nearest of every triangle (no candidate search)."""
    from toporig_cli.prior.surface import closest_point_triangles

    tri = v[f]
    pts, _ = closest_point_triangles(q[:, None], tri[None, :, 0], tri[None, :, 1],
                                     tri[None, :, 2])
    return np.linalg.norm(pts - q[:, None], axis=-1).min(1)


def test_index_queried_again_matches_one_shot_and_brute_force():
    v, f = _sphere()
    rng = np.random.default_rng(3)
    allowed = rng.random(len(f)) > 0.4
    index = TriangleIndex(v, f, allowed)
    for _ in range(2):  # a second query of the same index sees the same surface
        q = rng.normal(size=(300, 3)) * rng.uniform(0.8, 1.2, (300, 1))
        n = q / np.linalg.norm(q, axis=1, keepdims=True)
        got = index.closest(q, n, k=16, normal_min=0.35)
        want = closest_on_surface(v, f, q, n, allowed, 16, 0.35)
        for a, b in zip(got, want):
            assert np.array_equal(a, b)
        assert allowed[got[0]].all()
    face, bary, dist, _ = index.closest(q, k=32)
    on = np.einsum("mj,mjc->mc", bary, v[f[face]])
    assert np.allclose(np.linalg.norm(on - q, axis=1), dist, atol=1e-5)
    assert np.allclose(dist, _brute_distance(v, f[allowed], q), atol=1e-5)


def test_index_without_triangles_answers_nothing():
    v, f = _sphere()
    face, _, dist, ok = TriangleIndex(v, f, np.zeros(len(f), bool)).closest(np.zeros((4, 3)))
    assert (face == -1).all() and np.isinf(dist).all() and not ok.any()


def test_edge_counts_match_the_plain_unique():
    v, f = _sphere()
    open_f = f[v[f].mean(1)[:, 2] > 0.2]  # a cap: boundary edges on its rim
    for faces in (f, open_f):
        e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), 1)
        want, count = np.unique(e, axis=0, return_counts=True)
        got, got_count = edge_counts(faces)
        assert np.array_equal(got, want) and np.array_equal(got_count, count)
        assert np.array_equal(unique_edges(faces), want)
    assert len(boundary_edges(f)) == 0 and len(boundary_edges(open_f)) > 0
    assert edge_counts(np.zeros((0, 3), np.int64))[0].shape == (0, 2)


def _every_candidate(v: np.ndarray, f: np.ndarray, q: np.ndarray, n: np.ndarray | None, k: int,
                     normal_min: float, penalty: float) -> tuple[np.ndarray, np.ndarray]:
    """The closest of all ``k`` nearest-centroid candidates, each one solved (no pruning)."""
    from scipy.spatial import cKDTree

    from toporig_cli.prior.surface import closest_point_triangles, unit_face_normals

    _, idx = cKDTree(v[f].mean(1)).query(q, k=k)
    tri = (v[f[idx]] - q[:, None, None]).astype(np.float32)  # as the index solves them
    pts, _ = closest_point_triangles(np.zeros((len(q), 1, 3), np.float32), tri[:, :, 0], tri[:, :, 1],
                                     tri[:, :, 2])
    dist = np.linalg.norm(pts, axis=-1)
    if n is not None:
        ok = np.einsum("mci,mi->mc", unit_face_normals(v, f)[idx], n) >= normal_min
        dist_eff = np.where(ok | ~ok.any(1, keepdims=True), dist, dist + penalty)
    else:
        dist_eff = dist
    best = np.argmin(dist_eff, axis=1)
    rows = np.arange(len(q))
    return idx[rows, best], dist[rows, best]


def test_pruned_candidates_give_the_closest_of_all_candidates():
    """Only candidates whose centroid bound can beat the nearest centroid are solved; the
    answer is the one of solving all ``k``, with and without normals and penalties."""
    v, f = _sphere()
    rng = np.random.default_rng(5)
    q = rng.normal(size=(2000, 3)) * rng.uniform(0.9, 1.1, (2000, 1))
    n = rng.normal(size=(2000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    index = TriangleIndex(v, f)
    for normals, k, penalty in ((None, 16, np.inf), (n, 8, np.inf), (n, 16, 0.05)):
        face, _, dist, _ = index.closest(q, normals, k=k, normal_min=0.35,
                                         normal_penalty=penalty)
        want_face, want_dist = _every_candidate(v, f, q, normals, k, 0.35, penalty)
        assert np.array_equal(face, want_face)
        assert np.array_equal(dist, want_dist)


def test_blocks_are_equal_and_even():
    from toporig_cli.core.threads import WORKERS, blocks

    for n, most in ((4744, 4096), (10, 4096), (9000, 4096), (3, 4096), (1, 8), (0, 8)):
        parts = blocks(n, most)
        sizes = [p.stop - p.start for p in parts]
        assert sum(sizes) == n and all(0 < s <= most for s in sizes)
        assert parts == sorted(parts, key=lambda p: p.start)
        if n >= 2 * WORKERS:
            assert len(parts) % WORKERS == 0 and max(sizes) - min(sizes) <= 1
