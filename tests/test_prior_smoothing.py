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


def _every_face_torn(vertices: np.ndarray, faces: np.ndarray, delta: np.ndarray,
                     stretch: float) -> np.ndarray:
    """The fold/tear rule on every face, no shortcut: the reference ``torn_faces`` must equal."""
    v0 = np.asarray(vertices, np.float64)
    v1 = v0 + delta
    a, b, c = faces.T
    n0 = np.cross(v0[b] - v0[a], v0[c] - v0[a])
    bad = np.einsum("fc,fc->f", n0, np.cross(v1[b] - v1[a], v1[c] - v1[a])) < 0
    for p, q in ((a, b), (b, c), (c, a)):
        limit = stretch * np.maximum(np.linalg.norm(v0[p] - v0[q], axis=1), 1e-12)
        bad |= np.linalg.norm(v1[p] - v1[q], axis=1) > limit
    return bad


def test_torn_faces_equals_testing_every_face() -> None:
    """The prefilter skips only faces that cannot fold or tear, rounding included: random
    motion of every size; slivers far from the origin pinched to just inside the exact bound
    (middle corner down, ends up), where rounding of the full test decides; micro-edges
    stretched to the limit; zero-length edges; NaN and inf."""
    rng = np.random.default_rng(3)
    n = 4000
    v = rng.uniform(-1, 1, (3 * n, 3))
    faces = np.arange(3 * n).reshape(n, 3)
    q = n // 4
    sliver, micro = faces[:q], faces[q:2 * q]
    along, across = np.linalg.qr(rng.normal(size=(q, 3, 2)))[0].transpose(2, 0, 1)
    base = rng.uniform(100, 200, (q, 3))
    height = rng.uniform(1e-8, 3e-8, q)[:, None]
    v[sliver[:, 1]] = base
    v[sliver[:, 2]] = base + along
    v[sliver[:, 0]] = base + 0.5 * along + height * across
    v[micro[:, 1]] = v[micro[:, 0]] + rng.normal(size=(q, 3)) * 1e-11
    v[faces[2 * q:2 * q + 50, 1]] = v[faces[2 * q:2 * q + 50, 0]]
    for stretch in (1.5, 2.0, 3.0):
        for scale in (1e-13, 1e-11, 1e-9, 1e-6, 1e-3, 0.1, 1.0):
            delta = rng.normal(size=v.shape) * scale
            pinch = 0.5 * height * (1.0 - rng.uniform(1e-6, 2e-6, (q, 1))) * across
            delta[sliver[:, 0]] = -pinch
            delta[sliver[:, 1]] = delta[sliver[:, 2]] = pinch
            delta[micro[:, 1]] = (v[micro[:, 1]] - v[micro[:, 0]]) * (stretch - 1.0) \
                * rng.uniform(0.999, 1.0, (q, 1))
            delta[:5] = np.nan
            delta[5:8] = np.inf
            for d in (delta, delta.astype(np.float32)):
                with np.errstate(invalid="ignore"):  # inf - inf on the inf corners
                    np.testing.assert_array_equal(torn_faces(v, faces, d, stretch),
                                                  _every_face_torn(v, faces, d, stretch))
