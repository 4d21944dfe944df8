"""The correspondence prior (``prior.expressions``) and the corrective network on top of it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from fitting_cases import known_case, score
from synthetic_data import write_synthetic_dataset
from toporig_cli import controls
from toporig_cli.core.weld import weld
from toporig_cli.io import load_asset
from toporig_cli.model.inputs import mesh_inputs
from toporig_cli.model.network import NetworkConfig, TopoRigNet
from toporig_cli.prior.expressions import (CLASSICAL, CONFIDENCE_CHANNELS, PriorConfig,
                                          transfer_expressions)
from toporig_cli.prior.template import Template, bundled_template, bundled_template_path
from toporig_cli.rig.predict import correct_prior

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "head.glb"
CONTROLS = ("jawOpen", "eyeBlink_L", "mouthSmile_R", "browInnerUp_L")

PRIOR_MAE_BOUND_MM = 0.12
"""Prior on a remeshed random ICT identity (5 mm edges, MediaPipe landmarks detected on it):
mean over the 45 controls of the per-control MAE at 240 mm head height (> 0.01 mm mask).
Measured 0.053 mm (Q95 0.21, zero 0.90); the App. A fit-and-transfer bound on the same kind of
case is 0.15 mm with exact landmarks."""
PRIOR_VS_ZERO = 0.15


@pytest.fixture(scope="module")
def example():
    """The example head welded, with its detected landmarks (through ``rig_asset``'s path)."""
    from toporig_cli.landmarks.pipeline import detect_asset_landmarks

    asset = load_asset(EXAMPLE)
    mesh = weld(asset)
    return mesh, detect_asset_landmarks(asset, mesh).landmarks


def test_bundled_template_is_a_valid_template() -> None:
    t = bundled_template()
    assert bundled_template_path().is_file()
    assert t.deltas.shape == (controls.NUM_CONTROLS, len(t.vertices), 3)
    assert np.isfinite(t.landmarks).all(1).sum() >= 400
    jaw = np.linalg.norm(t.deltas[controls.ICT_NAMES.index("jawOpen")], axis=1)
    assert 2.0 < jaw.max() < 6.0  # centimetres: ICT's jaw opens ~4 cm at the chin


def test_template_file_roundtrip_and_rejects_garbage(tmp_path) -> None:
    from toporig_cli.errors import WeightsError

    t = bundled_template()
    path = tmp_path / "t.safetensors"
    t.save(path)
    back = Template.load(path)
    np.testing.assert_array_equal(back.faces, t.faces)
    np.testing.assert_allclose(back.deltas, t.deltas, atol=2e-3)
    np.testing.assert_allclose(back.identity, t.identity, atol=2e-3)
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00{}garbage")
    with pytest.raises(WeightsError):
        Template.load(bad)


def test_identity_fit_recovers_a_known_identity() -> None:
    """A head made of the template plus known identity weights (its own landmarks, a third of
    its triangles kept): the fitted template lies far nearer that head than the template does."""
    from toporig_cli.prior.identity import fit_identity

    t = bundled_template()
    assert t.identity is not None and t.identity.shape == (100, len(t.vertices), 3)
    w = np.random.default_rng(5).normal(0.0, 1.0, len(t.identity))
    head = t.vertices + np.tensordot(w, t.identity, axes=1)
    skin = t.group == 0
    faces = t.faces[skin[t.faces].all(1)][::3]
    mode_lm = np.einsum("mlkc,lk->mlc", t.identity[:, t.anchors.ids], t.anchors.weights)
    fitted = fit_identity(t.vertices, t.identity, skin, t.landmarks, mode_lm, head, faces,
                          t.anchors.evaluate(head))
    before = np.linalg.norm(t.vertices - head, axis=1)[skin].mean()
    after = np.linalg.norm(fitted - head, axis=1)[skin].mean()
    print(f"mean skin distance to the head: template {before:.3f} cm, fitted {after:.3f} cm")
    assert after < 0.4 * before  # measured 0.28 (the ridge keeps a little of the template)


def test_prior_is_permutation_equivariant(example) -> None:
    """Shuffling the head's vertex order shuffles the prior the same way."""
    mesh, lm = example
    rng = np.random.default_rng(3)
    perm = rng.permutation(len(mesh.vertices))
    inv = np.argsort(perm)
    a = transfer_expressions(mesh.vertices, mesh.faces, lm.points, CONTROLS)
    b = transfer_expressions(mesh.vertices[perm], inv[mesh.faces], lm.points, CONTROLS)
    np.testing.assert_allclose(b.deltas, a.deltas[:, perm], atol=1e-6)
    np.testing.assert_allclose(b.confidence, a.confidence[perm], atol=1e-6)
    assert a.confidence.shape == (len(mesh.vertices), len(CONFIDENCE_CHANNELS))


def test_prior_moves_the_right_parts(example) -> None:
    """jawOpen moves the chin down and leaves the forehead; a left blink moves the subject's
    left upper lid down and not the right one."""
    mesh, lm = example
    p = transfer_expressions(mesh.vertices, mesh.faces, lm.points, CONTROLS)
    up = lm.up
    scale = 240.0 / lm.head_height
    chin = np.argmin(np.linalg.norm(mesh.vertices - lm.points[152], axis=1))
    brow = np.argmin(np.linalg.norm(mesh.vertices - lm.points[10], axis=1))
    assert p.deltas[0][chin] @ up * scale < -5.0  # mm
    assert np.linalg.norm(p.deltas[0][brow]) * scale < 0.5

    def lid_drop_mm(landmark: int) -> float:
        """Largest downward motion of the eyeBlink_L target within 4 mm of a lid landmark."""
        near = np.linalg.norm(mesh.vertices - lm.points[landmark], axis=1) * scale < 4.0
        return float(-(p.deltas[1][near] @ up).min() * scale)

    assert lid_drop_mm(386) > 2.0  # MediaPipe 386: the subject's left upper lid
    assert lid_drop_mm(159) < 0.5


def test_registration_brings_the_template_onto_the_head(example) -> None:
    """The non-rigid refinement leaves the head's vertices much nearer their matched template
    points than the landmark warp alone (the classical rbf), and the affine delta map keeps
    the jaw's motion within a few percent of the copied one."""
    mesh, lm = example
    refined = transfer_expressions(mesh.vertices, mesh.faces, lm.points, CONTROLS)
    plain = transfer_expressions(mesh.vertices, mesh.faces, lm.points, CONTROLS, config=CLASSICAL)
    d_ref, d_plain = (np.median(p.confidence[:, 0]) for p in (refined, plain))
    print(f"median distance to the template: refined {d_ref:.4f}, plain {d_plain:.4f}")
    assert d_ref < 0.5 * d_plain
    jaw = [np.linalg.norm(p.deltas[0], axis=1).max() for p in (refined, plain)]
    assert 0.8 < jaw[0] / jaw[1] < 1.25


def test_untrained_corrective_network_is_exactly_the_prior(example) -> None:
    mesh, lm = example
    p = transfer_expressions(mesh.vertices, mesh.faces, lm.points, CONTROLS)
    torch.manual_seed(0)
    net = TopoRigNet(NetworkConfig(width=16, global_width=16, cond_width=16,
                                   prior_dim=3 + len(CONFIDENCE_CHANNELS))).eval()
    assert net.residual_is_zero()
    inputs = mesh_inputs(mesh.vertices, mesh.faces, lm.points, lm.up, lm.forward)
    out = correct_prior(net, inputs, p.deltas, p.confidence, CONTROLS)
    np.testing.assert_array_equal(out, p.deltas)
    # the network path itself (a residual head that is zero but not skipped) agrees too
    torch.nn.init.normal_(net.displacement[-1].weight, std=1e-30)
    slow = correct_prior(net, inputs, p.deltas, p.confidence, CONTROLS)
    np.testing.assert_allclose(slow, p.deltas, atol=1e-6 * np.abs(p.deltas).max())


def test_bundled_toporig_weights_are_corrective() -> None:
    from toporig_cli.model.checkpoint import bundled_weights, load_weights

    net, meta = load_weights(bundled_weights("toporig"))
    assert net.corrective
    paper, _ = load_weights(bundled_weights("paper"))
    assert not paper.corrective


def test_prior_error_on_a_remeshed_ict_identity(ict_dir) -> None:
    """Known answer: a remeshed random ICT identity in a random frame, landmarks detected by
    MediaPipe on the remeshed mesh (as `toporig rig` does)."""
    pytest.importorskip("mediapipe")
    from toporig_cli.data.ict import load_ict
    from toporig_cli.landmarks import detect_landmarks

    c = known_case(load_ict(ict_dir), 11)
    sim, rv, rf = c["sim"], c["rv"], c["rf"]
    head = sim.apply(rv)
    lm = detect_landmarks(head, rf, up=sim.rotation @ [0, 1, 0], forward=sim.rotation @ [0, 0, 1])
    maes = []
    for config in (CLASSICAL, None):
        p = transfer_expressions(head, rf, lm.points, controls.LEARNED,
                                 config=config or PriorConfig())
        s = score(sim.inverse().apply_vectors(p.deltas), c["ref"], c["to_mm"])
        maes.append(np.nanmean(s["mae"]))
    mae, zero = maes[1], np.nanmean(s["zero_mae"])
    print(f"prior MAE {mae:.3f} mm (Q95 {np.nanmean(s['q95']):.3f}), classical {maes[0]:.3f}, "
          f"zero {zero:.3f}")
    assert mae < PRIOR_MAE_BOUND_MM
    assert mae < PRIOR_VS_ZERO * zero
    assert mae < maes[0]


def test_bundled_correction_still_lowers_the_priors_error(ict_dir) -> None:
    """The bundled correction adds back the prior's repeated error as the prior makes it
    today: on three known remeshed ICT identities (landmarks detected and refined as `rig`
    does), the corrected prior's mean MAE is below the prior's. A correction fitted on an older
    prior fails this. It did before session 24's refit: 0.0834 mm against the prior's 0.0817.
    The refit gives 0.0797; the 544-identity fit of session 25 0.0788."""
    pytest.importorskip("mediapipe")
    from toporig_cli.data.ict import load_ict
    from toporig_cli.landmarks import detect_landmarks
    from toporig_cli.model.correction import corrected_deltas
    from toporig_cli.prior.refine import refine_points

    ict = load_ict(ict_dir)
    maes = np.zeros((3, 2))
    for row, seed in enumerate((11, 12, 13)):
        c = known_case(ict, seed)
        sim, rf = c["sim"], c["rf"]
        head = sim.apply(c["rv"])
        lm = detect_landmarks(head, rf, up=sim.rotation @ [0, 1, 0],
                              forward=sim.rotation @ [0, 0, 1])
        p = transfer_expressions(head, rf, refine_points(head, rf, lm.points)[0],
                                 controls.LEARNED)
        for col, deltas in enumerate((p.deltas, corrected_deltas(p))):
            maes[row, col] = np.nanmean(score(sim.inverse().apply_vectors(deltas), c["ref"],
                                              c["to_mm"])["mae"])
    print("prior / corrected MAE per case (mm):", maes.round(4).tolist())
    prior, corrected = maes.mean(0)
    assert corrected < prior, ("the bundled prior correction no longer lowers the prior's "
                               "error: refit it (toporig train --model correction)")


def test_short_training_beats_the_prior_on_validation(tmp_path) -> None:
    """`toporig train` (default --model toporig) on a tiny build: step 0 is the prior, and the
    best checkpoint's validation error ends below the prior's on every stream."""
    from typer.testing import CliRunner

    from toporig_cli.cli.app import app

    data = write_synthetic_dataset(tmp_path / "data", identities=6)
    run = tmp_path / "run"
    res = CliRunner().invoke(app, ["train", "--data", str(data), "--out", str(run), "--epochs",
                                   "4", "--width", "16", "--threads", "1", "--lr", "2e-3"])
    assert res.exit_code == 0, res.output
    vals = [json.loads(line)["val"] for line in (run / "log.jsonl").read_text().splitlines()
            if '"val"' in line]
    first = vals[0]
    for stream in ("ict", "transfer"):
        assert first[stream]["model"]["mae_mm"] == pytest.approx(first[stream]["prior"]["mae_mm"])
    best = json.loads((run / "best.json").read_text())["val"]
    for stream in ("ict", "transfer"):
        assert best[stream]["model"]["mae_mm"] < best[stream]["prior"]["mae_mm"]


def test_eye_socket_vertices_take_the_sockets_blink(ict_dir) -> None:
    """A PCA identity in ICT topology with its eye sockets and eyeballs: the blink is carried
    from the template's own sockets (``INNER_SKIN``). Measured 0.061 mm MAE over the moving
    vertices; a template without the sockets gives 0.167 (socket vertices drew from the
    outer lid)."""
    pytest.importorskip("mediapipe")
    from toporig_cli.data.build import weld_sample
    from toporig_cli.data.ict import load_ict
    from toporig_cli.data.variants import VariantSpec, make_variant
    from toporig_cli.landmarks import detect_landmarks

    ict = load_ict(ict_dir)
    var = make_variant(ict, VariantSpec(("skin", "eye_sockets", "eyeballs"), neck_cut_y=-12.0))
    coeffs = np.random.default_rng(1).normal(size=len(ict.identity_modes))
    neutral = ict.neutral + np.tensordot(coeffs, ict.identity_modes, axes=1)
    k = controls.ICT_NAMES.index("eyeBlink_L")
    v, f, d, _ = weld_sample(neutral[var.vertex_ids].astype(np.float64), var.faces,
                             ict.expressions[[k]][:, var.vertex_ids],
                             np.zeros(len(var.vertex_ids), bool))
    lm = detect_landmarks(v, f, up=np.array([0.0, 1.0, 0.0]), forward=np.array([0.0, 0.0, 1.0]))
    p = transfer_expressions(v, f, lm.points, ("eyeBlink_L",))
    ref = d[0].astype(np.float64)
    moving = np.linalg.norm(ref, axis=1) > 1e-3  # cm
    mae_mm = 10.0 * np.abs(p.deltas[0] - ref)[moving].mean()
    print(f"blink MAE {mae_mm:.3f} mm over {moving.sum()} moving vertices")
    assert moving.sum() > 500
    assert mae_mm < 0.1


def test_upper_teeth_stay_when_the_jaw_opens(ict_dir) -> None:
    """A closed-mouth ICT identity with its teeth and gums: on jawOpen no upper tooth moves
    (``jaw_sides``; without it some upper-tooth vertices drew from the lower teeth, 1 mm
    away, and opened 10 mm with the jaw) and the lower teeth follow the jaw."""
    pytest.importorskip("mediapipe")
    from toporig_cli.data.build import weld_sample
    from toporig_cli.data.ict import load_ict
    from toporig_cli.data.variants import GROUP_ID, VariantSpec, make_variant, vertex_groups
    from toporig_cli.landmarks import detect_landmarks

    ict = load_ict(ict_dir)
    var = make_variant(ict, VariantSpec(("skin", "mouth_socket", "gums_tongue", "teeth"),
                                        neck_cut_y=-12.0))
    coeffs = np.random.default_rng(1).normal(size=len(ict.identity_modes))
    neutral = ict.neutral + np.tensordot(coeffs, ict.identity_modes, axes=1)
    k = controls.ICT_NAMES.index("jawOpen")
    teeth = vertex_groups(ict)[var.vertex_ids] == GROUP_ID["teeth"]
    v, f, d, teeth = weld_sample(neutral[var.vertex_ids].astype(np.float64), var.faces,
                                 ict.expressions[[k]][:, var.vertex_ids], teeth)
    lm = detect_landmarks(v, f, up=np.array([0.0, 1.0, 0.0]), forward=np.array([0.0, 0.0, 1.0]))
    p = transfer_expressions(v, f, lm.points, ("jawOpen",))
    ref = np.linalg.norm(d[0], axis=1)
    upper, lower = teeth & (ref < 0.01), teeth & (ref > 0.5)  # cm
    motion = np.linalg.norm(p.deltas[0], axis=1)
    print(f"upper teeth: largest motion {10 * motion[upper].max():.2f} mm; lower teeth error "
          f"{10 * np.linalg.norm(p.deltas[0] - d[0], axis=1)[lower].mean():.2f} mm")
    assert upper.sum() > 1000 and lower.sum() > 1000
    assert motion[upper].max() < 0.05
    assert np.median(motion[lower] / ref[lower]) > 0.9


@pytest.mark.parametrize("welded", [True, False], ids=["welded", "separate"])
def test_lash_cards_take_lash_motion(ict_dir, welded) -> None:
    """A PCA identity in ICT topology with its eyelash cards, welded to the lid margins (as the
    data build welds them: one component with the skin) or as separate cards: the blink swings
    them as the template's own lashes swing. Measured MAE over the moving lash vertices (3.0 mm
    mean motion): 0.29 mm welded, 0.26 separate; the template without its lashes gives 1.73 and
    1.51 (the cards drew from the skin behind them). The skin stays at 0.054-0.058 either way."""
    pytest.importorskip("mediapipe")
    from toporig_cli.data.build import weld_sample
    from toporig_cli.data.ict import load_ict
    from toporig_cli.data.variants import VariantSpec, make_variant
    from toporig_cli.landmarks import detect_landmarks
    from toporig_cli.prior.template import LASHES

    ict = load_ict(ict_dir)
    var = make_variant(ict, VariantSpec(("skin", "eyelashes"), neck_cut_y=-12.0))
    coeffs = np.random.default_rng(1).normal(size=len(ict.identity_modes))
    neutral = ict.neutral + np.tensordot(coeffs, ict.identity_modes, axes=1)
    k = controls.ICT_NAMES.index("eyeBlink_L")
    v = neutral[var.vertex_ids].astype(np.float64)
    d = ict.expressions[[k]][:, var.vertex_ids]
    lash = ict.part_mask("eyelashes")[var.vertex_ids]
    f = var.faces
    if welded:
        v, f, d, lash = weld_sample(v, f, d, lash)
    lm = detect_landmarks(v, f, up=np.array([0.0, 1.0, 0.0]), forward=np.array([0.0, 0.0, 1.0]))
    t = bundled_template()
    n = int((t.group != LASHES).sum())
    bare = Template(t.vertices[:n], t.faces[(t.faces < n).all(1)], t.deltas[:, :n], t.group[:n],
                    t.anchors, identity=t.identity[:, :n])
    ref = d[0].astype(np.float64)
    moving = np.linalg.norm(ref, axis=1) > 1e-3  # cm
    mae = {}
    for name, tmpl in (("lashes", t), ("bare", bare)):
        p = transfer_expressions(v, f, lm.points, ("eyeBlink_L",), template=tmpl)
        err = 10.0 * np.abs(p.deltas[0] - ref)
        mae[name] = (err[lash & moving].mean(), err[~lash & moving].mean())
    print(f"blink MAE mm (lashes, skin): {mae}")
    assert (lash & moving).sum() > 500
    assert mae["lashes"][0] < 0.45 and mae["lashes"][0] < 0.3 * mae["bare"][0]
    assert mae["lashes"][1] < 0.1


def test_tps_warp_is_scipys_thin_plate_spline() -> None:
    """``tps_warp`` solves RBFInterpolator's thin-plate system itself (no scipy.interpolate
    import on the rig's path): the same warp, stiff or tight, to rounding."""
    from scipy.interpolate import RBFInterpolator

    from toporig_cli.prior.expressions import tps_warp

    t = bundled_template()
    src = t.landmarks[np.isfinite(t.landmarks).all(1)]
    dst = src + np.random.default_rng(3).normal(0.0, 0.3, src.shape)
    spread = float(((src - src.mean(0)) ** 2).sum(1).mean())
    for smoothing in (10.0, 1e-3):
        ref = RBFInterpolator(src, dst - src, kernel="thin_plate_spline", degree=1,
                              smoothing=smoothing * spread)(t.vertices)
        assert np.abs(tps_warp(src, dst, t.vertices, smoothing) - t.vertices - ref).max() < 1e-8
