"""``rig.slivers``: vertices joined by a sliver edge get one motion; the rest keep theirs."""

import numpy as np

from toporig_cli.rig.slivers import sliver_groups, tie_slivers


def _grid_with_sliver():
    """A 6 x 6 unit grid whose vertex 14 is split into 14 and a copy 0.01 away, joined to it by
    sliver triangles."""
    n = 6
    xs, ys = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float))
    v = np.stack([xs.ravel(), ys.ravel(), np.zeros(n * n)], 1)
    g = np.arange(n * n).reshape(n, n)
    quads = np.stack([g[:-1, :-1], g[:-1, 1:], g[1:, 1:], g[1:, :-1]], -1).reshape(-1, 4)
    faces = np.r_[quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]]
    copy = len(v)
    v = np.r_[v, v[14:15] + [0.01, 0.0, 0.0]]
    faces = np.r_[faces, [[14, copy, 15], [14, 20, copy]]]
    return v, faces, copy


def test_sliver_ends_move_together_and_others_do_not_change():
    v, faces, copy = _grid_with_sliver()
    ids, group = sliver_groups(v, faces)
    assert sorted(ids.tolist()) == [14, copy] and len(set(group.tolist())) == 1
    rng = np.random.default_rng(0)
    deltas = rng.normal(size=(3, len(v), 3)).astype(np.float32)
    before = deltas.copy()
    tie_slivers(deltas, (ids, group))
    np.testing.assert_allclose(deltas[:, 14], deltas[:, copy])
    np.testing.assert_allclose(deltas[:, 14], 0.5 * (before[:, 14] + before[:, copy]), rtol=1e-6)
    others = np.setdiff1d(np.arange(len(v)), [14, copy])
    np.testing.assert_array_equal(deltas[:, others], before[:, others])


def test_rigid_parts_and_meshes_without_slivers_are_left_alone():
    v, faces, copy = _grid_with_sliver()
    assert len(sliver_groups(v, faces, skip=np.array([copy]))[0]) == 0
    assert len(sliver_groups(v[:36], faces[:50])[0]) == 0
