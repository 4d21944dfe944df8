"""Transfer: closest points against a brute-force reference, and the known-answer error bound."""

from __future__ import annotations

import numpy as np

from toporig_cli.data import transfer as tr
from toporig_cli.data import transfer_error
from toporig_cli.prior import surface
from toporig_cli.data.ict import load_ict


def _naive_closest(p, a, b, c, n=60):
    """Dense barycentric sampling of the triangle (reference)."""
    u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    ok = u + v <= 1
    u, v = u[ok], v[ok]
    pts = a + u[:, None] * (b - a) + v[:, None] * (c - a)
    return np.linalg.norm(pts - p, axis=1).min()


def test_closest_point_matches_reference():
    rng = np.random.default_rng(0)
    for _ in range(40):
        a, b, c, p = rng.normal(size=(4, 3))
        q, bary = surface.closest_point_triangles(p, a, b, c)
        assert bary.min() >= 0 and abs(bary.sum() - 1) < 1e-9
        d = np.linalg.norm(q - p)
        assert d <= _naive_closest(p, a, b, c) + 1e-9
        assert d >= _naive_closest(p, a, b, c) - 0.05 * np.ptp([a, b, c])


def test_transfer_error_on_known_case_is_bounded(ict_dir):
    """Bound: on a decimated identity moved up to 0.5 mm off its surface (mm at a 240 mm head),
    every kept control has mean error over moving vertices < 0.5 mm, p95 < 1.5 mm and relative
    error < 0.2; the dropped eyelid controls stay under 0.6 mm mean / 0.5 relative; the
    constrained transfer beats plain closest-point transfer."""
    from toporig_cli.controls import LEARNED, STREAM2_DROPPED

    model = load_ict(ict_dir)
    st = transfer_error.measure_transfer_error(model, LEARNED, num_identities=1,
                                               ops=("decimate",))
    kept = np.array([n not in STREAM2_DROPPED for n in LEARNED])
    assert st.mean_mm[kept].max() < 0.5 and st.p95_mm[kept].max() < 1.5
    assert st.relative[kept].max() < 0.2
    assert st.mean_mm[~kept].max() < 0.6 and st.relative[~kept].max() < 0.5
    assert st.relative.mean() < st.naive_relative.mean()
    assert set(transfer_error.select_unreliable(st, 4)) <= set(STREAM2_DROPPED) | {"eyeSquint_L",
                                                                      "eyeSquint_R"}


def test_exact_remesh_recovers_ict_deltas(ict_dir):
    """A remesh carried back through known surface points gives the ICT deltas at its
    vertices exactly, and an unchanged surface transfers with ~zero error."""
    from toporig_cli.controls import ICT_NAMES
    from toporig_cli.data import variants as var
    from toporig_cli.data.remesh import RemeshSpec

    m = load_ict(ict_dir)
    v = var.make_variant(m, var.VariantSpec(groups=("skin", "mouth_socket")))
    src = m.neutral[v.vertex_ids]
    groups = var.vertex_groups(m)[v.vertex_ids]
    jaw = m.expression("jawOpen")[v.vertex_ids].astype(np.float64)
    q0, nf, face, bary = tr.provenance_remesh(src, v.faces, groups, 0.5 * jaw,
                                              RemeshSpec("decimate", 3000))
    # carried-back vertices lie on the neutral surface
    _, _, dist, _ = surface.closest_on_surface(src, v.faces, q0, None, None, k=8)
    assert dist.max() < 1e-3  # 0.01 mm (candidate search is approximate)
    k = [ICT_NAMES.index("jawOpen")]
    d = m.expressions[k][:, v.vertex_ids]
    truth = tr.barycentric_truth(d, v.faces, face, bary)
    pred, _ = tr.transfer(src, v.faces, d, groups, q0, nf, ("jawOpen",))
    err = np.linalg.norm(pred - truth, axis=2) * 240 / np.ptp(m.neutral[:, 1])
    assert np.percentile(err, 99) < 0.1
