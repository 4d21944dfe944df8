"""Tests of the classical fit-and-transfer pipeline (toporig_cli.prior.transfer)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import fitting_cases
from fitting_cases import score
from toporig_cli import controls
from toporig_cli.prior.align import Similarity, align_landmarks, umeyama
from toporig_cli.prior.fit import TemplateAnchors, compatible_query
from toporig_cli.prior.seams import MULTIPIE_SEAMS, seam_labels
from toporig_cli.prior.transfer import TransferConfig, fit_and_transfer, transfer_deltas
from toporig_cli.errors import InputError, LandmarkError

TRANSFER_MAE_BOUND_MM = 0.15
"""Known case (68 exact landmarks, 5 mm remesh): mean over controls of the per-control MAE at
240 mm head height, on vertices whose true displacement exceeds 0.01 mm."""
TRANSFER_VS_ZERO = 0.25
"""...and at most this fraction of the zero-displacement baseline's MAE on the same mask."""


def test_align_recovers_similarity_despite_outliers() -> None:
    rng = np.random.default_rng(0)
    src = rng.normal(size=(60, 3)) * 5
    truth = Similarity(3.7, Rotation.from_rotvec([0.3, -1.2, 0.5]).as_matrix(),
                         np.array([10.0, -4.0, 2.5]))
    dst = truth.apply(src)
    dst[:8] += rng.normal(size=(8, 3)) * 20  # 13 % gross outliers
    dst[8:10] = np.nan
    tf, inliers = align_landmarks(src, dst, trim_percentile=80.0)
    assert not inliers[:10].any()
    assert tf.scale == pytest.approx(3.7, rel=1e-9)
    np.testing.assert_allclose(tf.rotation, truth.rotation, atol=1e-9)
    np.testing.assert_allclose(tf.translation, truth.translation, atol=1e-8)
    inv = tf.inverse()
    np.testing.assert_allclose(inv.apply(tf.apply(src)), src, atol=1e-9)
    np.testing.assert_allclose(inv.apply_vectors(tf.apply_vectors(src)), src, atol=1e-9)


def test_align_needs_four_landmarks() -> None:
    with pytest.raises(LandmarkError):
        align_landmarks(np.zeros((3, 3)), np.zeros((3, 3)))


def test_compatible_query_matches_brute_force() -> None:
    rng = np.random.default_rng(1)
    pts, q = rng.random((500, 3)), rng.random((80, 3))
    nrm = rng.normal(size=(500, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    qn = rng.normal(size=(80, 3))
    qn /= np.linalg.norm(qn, axis=1, keepdims=True)
    lab, qlab = rng.integers(0, 3, 500), rng.integers(0, 3, 80)
    idx, dist = compatible_query(q, qn, qlab, pts, nrm, lab, k=500, min_dot=0.2)
    for i in range(len(q)):  # naive reference
        ok = ((lab == qlab[i]) | (lab == 0) | (qlab[i] == 0)) & (nrm @ qn[i] > 0.2)
        d = np.where(ok, np.linalg.norm(pts - q[i], axis=1), np.inf)
        assert idx[i] == np.argmin(d) and dist[i] == pytest.approx(d.min())


def test_transfer_onto_source_vertices_is_exact() -> None:
    rng = np.random.default_rng(2)
    src = rng.random((300, 3))
    nrm = np.tile([0.0, 0.0, 1.0], (300, 1))
    deltas = rng.normal(size=(4, 300, 3)).astype(np.float32)
    out = transfer_deltas(src, nrm, np.zeros(300, int), src, nrm, np.zeros(300, int),
                            deltas, TransferConfig(sigma=1e-3))
    np.testing.assert_allclose(out, deltas, atol=1e-6)
    # opposite normals never exchange motion
    out = transfer_deltas(src, -nrm, np.zeros(300, int), src, nrm, np.zeros(300, int),
                            deltas)
    assert not out.any()


def test_seam_labels_split_upper_and_lower() -> None:
    lm = np.zeros((68, 3))
    xs = np.linspace(-2, 2, 5)
    lm[[60, 61, 62, 63, 64], 0] = xs
    lm[[60, 67, 66, 65, 64], 0] = xs
    lm[[36, 37, 38, 39, 42, 43, 44, 45, 41, 40, 47, 46], :] = np.nan
    pts = np.array([[0.0, 0.5, 0.0], [0.0, -0.5, 0.0], [0.0, 5.0, 0.0]])
    lab = seam_labels(pts, lm, np.array([0.0, 1.0, 0.0]), MULTIPIE_SEAMS, 2.0)
    assert lab.tolist() == [1, 2, 0]


@pytest.fixture(scope="module")
def ict(ict_dir):
    from toporig_cli.data.ict import load_ict

    return load_ict(ict_dir)


@pytest.fixture(scope="module")
def known_case(ict):
    """A remeshed random ICT identity (with eyeballs) in a random frame and its exact deltas."""
    return fitting_cases.known_case(ict, 7)


def _check(res, case) -> dict:
    sim = case["sim"]
    assert res.deltas.shape == (len(controls.LEARNED), len(case["rv"]), 3)
    assert res.deltas.dtype == np.float32
    assert res.fitted_ict.shape == (26719, 3)
    pred = sim.inverse().apply_vectors(res.deltas)  # target frame -> ICT centimetres
    s = score(pred, case["ref"], case["to_mm"])
    mae, zero = np.nanmean(s["mae"]), np.nanmean(s["zero_mae"])
    print(f"transfer MAE {mae:.3f} mm (Q95 {np.nanmean(s['q95']):.3f}), zero {zero:.3f} mm, "
          f"{res.timings['total']:.1f} s")
    assert mae < TRANSFER_MAE_BOUND_MM
    assert mae < TRANSFER_VS_ZERO * zero
    return s


def test_fit_and_transfer_known_case_68(ict, known_case) -> None:
    c = known_case
    lm = c["sim"].apply(c["v"][ict.landmarks68])  # exact correspondences
    res = fit_and_transfer(c["sim"].apply(c["rv"]), c["rf"], lm, ict,
                             template_anchors=TemplateAnchors.from_vertices(ict.landmarks68))
    _check(res, c)
    # the fitted neutral lands on the target surface (in the target's frame)
    fitted = c["sim"].inverse().apply(res.fitted_ict[:9409])
    pro = umeyama(fitted, c["v"][:9409])
    err = np.linalg.norm(pro.apply(fitted) - c["v"][:9409], axis=1) * c["to_mm"]
    assert np.median(err) < 2.0


def test_transfer_cli_end_to_end(ict_dir, known_case, tmp_path) -> None:
    """`toporig transfer` on the known case (detected landmarks): a valid GLB whose 45 ARKit
    morph targets match the known answer."""
    pytest.importorskip("mediapipe")
    import trimesh
    from scipy.spatial import cKDTree
    from typer.testing import CliRunner

    import readback
    from toporig_cli.cli.app import app

    c = known_case
    head = tmp_path / "head.obj"
    trimesh.Trimesh(c["sim"].apply(c["rv"]), c["rf"], process=False).export(head)
    out = tmp_path / "rigged.glb"
    result = CliRunner().invoke(app, ["transfer", str(head), "-o", str(out), "--ict",
                                      str(ict_dir)])
    assert result.exit_code == 0, result.output
    g = readback.load(out)
    prim = readback.primitive(g, 0, 0)
    names = g.meshes[0].extras["targetNames"]
    assert names == [controls.BY_NAME[n].arkit for n in controls.LEARNED]
    _, order = cKDTree(c["sim"].apply(c["rv"])).query(prim["POSITION"])
    deltas = np.stack([t["POSITION"] for t in prim["targets"]])  # world = target frame
    pred = c["sim"].inverse().apply_vectors(deltas.astype(np.float64))
    s = score(pred, c["ref"][:, order], c["to_mm"])
    mae, zero = np.nanmean(s["mae"]), np.nanmean(s["zero_mae"])
    print(f"CLI transfer MAE {mae:.3f} mm (Q95 {np.nanmean(s['q95']):.3f}), zero {zero:.3f}")
    assert mae < TRANSFER_MAE_BOUND_MM and mae < TRANSFER_VS_ZERO * zero
    # refuses to overwrite without --force
    again = CliRunner().invoke(app, ["transfer", str(head), "-o", str(out), "--ict",
                                     str(ict_dir)])
    assert again.exit_code != 0


def test_fit_and_transfer_rejects_bad_input(ict) -> None:
    with pytest.raises(InputError):
        fit_and_transfer(np.zeros((5, 2)), np.zeros((1, 3), int), np.zeros((68, 3)), ict,
                         template_anchors=TemplateAnchors.from_vertices(ict.landmarks68))
    with pytest.raises(InputError):
        fit_and_transfer(np.zeros((5, 3)), np.zeros((1, 3), int), np.zeros((5, 3)), ict,
                           template_anchors=TemplateAnchors.from_vertices(ict.landmarks68))


def test_fit_and_transfer_with_almost_no_opening_border(ict, monkeypatch) -> None:
    """An eyeless sculpt whose remeshed mouth leaves only a border sample or two near the seams
    (it crashed: the border match asked for 4 neighbours) still gets a transfer that moves."""
    pytest.importorskip("mediapipe")
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from detection_cases import CLASSES, CaseMaker
    from toporig_cli.data.anchors import ict_landmark_anchors
    from toporig_cli.data.remesh import RemeshSpec, remesh
    from toporig_cli.landmarks import detect_landmarks

    anchors = ict_landmark_anchors(ict)
    case = CaseMaker(ict, anchors).make(
        "eyeless", 2001, np.random.default_rng([2001, 0, CLASSES.index("eyeless")]), 0)
    v, f = remesh(case.vertices, case.faces, RemeshSpec("isotropic", 13084))
    lm = detect_landmarks(v, f, up=np.array([0.0, 1.0, 0.0]),
                          forward=np.array([0.0, 0.0, 1.0])).points
    import toporig_cli.prior.fit as fit

    borders, kept = [], []  # how many target border samples the fit keeps near the seams
    real_boundary, real_near = fit.sample_boundary, fit.near_seams

    def boundary(*args, **kwargs):
        borders.append(real_boundary(*args, **kwargs))
        return borders[-1]

    def near(points, *args, **kwargs):
        out = real_near(points, *args, **kwargs)
        if any(points is b[0] for b in borders):
            kept.append(int(out.sum()))
        return out

    monkeypatch.setattr(fit, "sample_boundary", boundary)
    monkeypatch.setattr(fit, "near_seams", near)
    res = fit_and_transfer(v, f, lm, ict, template_anchors=anchors)
    assert kept and 0 < kept[0] < 4, kept  # the case this test is about
    moves = np.linalg.norm(res.deltas, axis=2).max(1)
    for name in ("jawOpen", "eyeBlink_L", "mouthSmile_R"):
        assert moves[controls.LEARNED.index(name)] > 0.1  # cm
