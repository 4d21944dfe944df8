"""``prior.smoothing``: averaging the carried deltas only where a target folds or tears."""

from __future__ import annotations

import numpy as np

from toporig_cli.prior.smoothing import smooth_folds, smooth_within, torn_faces


def _grid(n: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """An n x n vertex grid in the z = 0 plane, unit spacing, two triangles per cell."""
    y, x = np.mgrid[0:n, 0:n]
    v = np.c_[x.ravel(), y.ravel(), np.zeros(n * n)].astype(float)
    i = np.arange(n * n).reshape(n, n)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel()
    return v, np.r_[np.c_[a, b, d], np.c_[a, d, c]]


def test_torn_faces_finds_a_flip_and_a_stretch() -> None:
    v, f = _grid()
    smooth = np.c_[0.1 * v[:, 0], np.zeros((len(v), 2))]  # a gentle shear: nothing torn
    assert not torn_faces(v, f, smooth, 2.0).any()
    flip = np.zeros_like(v)
    flip[5 * 12 + 5] = (2.5, 0.0, 0.0)  # dragged past its neighbours: faces turn over
    assert torn_faces(v, f, flip, 2.0).sum() >= 2
    pull = np.zeros_like(v)
    pull[5 * 12 + 5] = (0.0, 0.0, 3.0)  # lifted off the plane: edges stretch past 2x
    bad = torn_faces(v, f, pull, 2.0)
    assert bad.any() and (f[bad] == 5 * 12 + 5).any(1).all()


def test_smooth_folds_repairs_a_jump_and_leaves_the_rest_exact() -> None:
    """A smooth field with one vertex jumping (a closest point on the wrong triangle): the
    averaging removes the fold around it, and every vertex more than two rings away keeps its
    delta bit for bit (global smoothing moves them all)."""
    v, f = _grid()
    field = np.c_[0.2 * np.sin(v[:, 0] / 3), 0.1 * v[:, 1] / 12, np.zeros(len(v))]
    d = field.copy()
    jump = 6 * 12 + 6
    d[jump] += (2.5, 0.0, 0.0)
    group, label, frozen = np.zeros(len(v), int), np.zeros(len(v), int), np.zeros(len(v), bool)
    deltas = np.stack([d, field]).astype(np.float32)
    out = smooth_folds(deltas, v, f, group, label, frozen, passes=2, rings=1, stretch=2.0)
    assert torn_faces(v, f, d, 2.0).any()
    assert not torn_faces(v, f, out[0], 2.0).any()
    far = np.abs(v[:, :2] - v[jump, :2]).max(1) > 2
    assert np.array_equal(out[0][far], deltas[0][far])
    assert np.array_equal(out[1], deltas[1])  # nothing torn: untouched
    blurred = smooth_within(deltas, f, group, label, frozen, 2)
    assert not np.array_equal(blurred[1], deltas[1])


def test_smooth_folds_does_not_average_across_a_seam() -> None:
    """Two sides of a seam (labels 1 and 2, as upper and lower lip): a jump on one side is
    averaged with its own side only, so the other side keeps its motion exactly."""
    v, f = _grid()
    label = np.where(v[:, 1] < 6, 1, 2)
    d = np.zeros_like(v)
    d[label == 2] = (0.0, 0.5, 0.0)
    jump = 6 * 12 + 6  # first row of the upper side
    d[jump] = (2.5, 0.5, 0.0)
    out = smooth_folds(d[None].astype(np.float32), v, f, np.zeros(len(v), int), label,
                       np.zeros(len(v), bool), passes=2, rings=1, stretch=2.0)[0]
    assert np.array_equal(out[label == 1], d[label == 1].astype(np.float32))
    assert abs(out[jump, 0]) < 2.5
