"""Identity synthesis: warps are applied consistently to neutral and expressions."""

from __future__ import annotations

import numpy as np
import pytest

from toporig_cli.data import identities as idn
from toporig_cli.data import variants as var
from toporig_cli.data.ict import load_ict


@pytest.fixture(scope="module")
def model(ict_dir):
    return load_ict(ict_dir)


def test_warp_consistency(model):
    rng = np.random.default_rng(3)
    neutral = model.neutral + np.tensordot(rng.normal(size=100), model.identity_modes, axes=1)
    warp = idn.random_warp(rng, model, neutral, strength=1.5)
    while len(warp.ops) < 3:
        warp = idn.random_warp(rng, model, neutral, strength=1.5)
    deltas = model.expressions[[0, 26, 45]].copy()
    deltas[1, :100] = 0.0
    zero = np.zeros((1,) + deltas.shape[1:], np.float32)
    wn, wd = idn.apply_warp(warp, neutral, np.concatenate([deltas, zero]))
    # a zero expression stays exactly zero, and so do untouched vertices
    assert np.all(wd[3] == 0.0)
    still = np.all(deltas[1] == 0, axis=1)
    assert np.all(wd[1][still] == 0.0)
    # the warped delta is warp(n + d) - warp(n), i.e. J d to first order
    eps = 1e-3
    small = deltas[0].astype(np.float64) * eps
    _, wsmall = idn.apply_warp(warp, neutral, small[None].astype(np.float32))
    h = 1e-4
    jd = (warp(neutral + h * deltas[0]) - warp(neutral - h * deltas[0])) / (2 * h) * eps
    np.testing.assert_allclose(wsmall[0], jd, atol=2e-6)
    # the warp actually did something and is smooth (no folding: moved less than a few cm)
    assert np.abs(wn - neutral).max() > 0.05
    assert np.abs(wn - neutral).max() < 5.0


def test_placement_maps_points_and_vectors_alike(model):
    rng = np.random.default_rng(0)
    pl = idn.random_placement(rng)
    p = model.neutral[:50]
    d = model.expressions[26, :50].astype(np.float64)
    np.testing.assert_allclose(pl.points(p + d) - pl.points(p), pl.vectors(d), rtol=1e-9,
                               atol=1e-9 * idn.UNITS[pl.unit] * 100)
    assert abs(np.linalg.norm(pl.up) - 1) < 1e-9 and abs(pl.up @ pl.forward) < 1e-9


def test_variants_keep_face_and_order(model):
    rng = np.random.default_rng(1)
    for _ in range(5):
        spec = var.random_spec(rng)
        v = var.make_variant(model, spec)
        assert np.all(np.diff(v.vertex_ids) > 0)
        assert v.faces.max() == len(v.vertex_ids) - 1
        # the narrow face is always complete
        assert np.isin(np.arange(6706), v.vertex_ids).all()
        assert ("eyeballs" in spec.groups) == np.isin(21451, v.vertex_ids)
