"""Stage 2: the image-supervised losses (hand-computed cases), the image-pairs layout and
targets on real renders of an ICT-built head, and `toporig train --stage 2`."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from toporig_cli.cli.app import app
from toporig_cli.train import image_losses as il

sys.path.insert(0, str(Path(__file__).parent))
from synthetic_data import write_synthetic_dataset  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "src" / "toporig_cli" / "weights" / "toporig-paper.safetensors"


def test_blink_target_closes_the_gap_0_8_and_0_2() -> None:
    p0 = torch.zeros(24, 2)
    p0[1] = torch.tensor([0.0, 1.0])  # pair 0: upper (row 0) at 0, lower (row 1) at 1
    motion, gap = il.blink_targets(p0, torch.tensor([[0, 1]]), 2.0)
    assert torch.allclose(motion[0], torch.tensor([0.0, 0.4]))  # 0.8 of the way, / width 2
    assert torch.allclose(motion[1], torch.tensor([0.0, -0.1]))  # 0.2 of the way up
    assert torch.allclose(gap, torch.tensor([0.5]))  # gap 1 closed fully, / width 2
    assert torch.count_nonzero(motion[2:]) == 0


def test_eyelid_motion_subtracts_corner_motion() -> None:
    p0 = torch.zeros(24, 2)
    p1 = torch.zeros(1, 24, 2)
    p1[0, 0] = torch.tensor([0.0, 0.1])  # one right-eye lid point moves down 0.1
    p1[0, 20:22] = torch.tensor([0.02, 0.0])  # the right eye's corners move right 0.02
    loss = il.eyelid_motion_loss(p0, p1, torch.from_numpy(il.CORNER_ROWS), torch.zeros(1, 20, 2),
                                 1.0)
    # right-eye rows: x = -0.02 (quadratic zone: 0.5 x^2 / 0.05 = 0.004); row 0 y = 0.1 (linear
    # zone: 0.1 - 0.025); the left eye does not move. Mean over 20 x 2 entries.
    assert loss.item() == pytest.approx((10 * 0.004 + 0.075) / 40, rel=1e-5)


def test_gap_depth_flow_anchor_terms_hand_computed() -> None:
    pairs = torch.from_numpy(il.PAIR_ROWS)
    p0 = torch.zeros(24, 2)
    p0[1, 1] = 1.0  # pair 0 gap 1
    p1 = p0.clone()[None]
    p1[0, 1, 1] = 0.5  # -> gap 0.5: reduction 0.5
    assert il.eyelid_gap_loss(p0, p1, pairs, torch.zeros(1, 10), 1.0).item() == \
        pytest.approx((0.5 - 0.025) / 10)
    assert il.eyelid_gap_loss(p0, p1, pairs, torch.tensor([[0.5] + [0.0] * 9]), 1.0).item() == 0
    assert il.depth_anchor_loss(torch.full((1, 4), 0.02), 1.0).item() == pytest.approx(0.015)
    d = torch.tensor([[[0.03, 0.0]]])
    expected = (np.sqrt(0.03 ** 2 + 0.01 ** 2) - 0.01) / 2
    assert il.flow_loss(d, torch.zeros_like(d)).item() == pytest.approx(expected, rel=1e-5)
    pred = torch.tensor([[[1.0, 0, 0], [9.0, 9, 9], [0, 2.0, 0]]])
    assert il.anchor_loss(pred, torch.tensor([True, False, True])).item() == pytest.approx(2.5)


def test_synchronize_coincident_averages_split_copies() -> None:
    pred = torch.tensor([[[1.0, 0, 0], [5.0, 5, 5], [3.0, 0, 0]]])
    out = il.synchronize_coincident(pred, torch.tensor([0, 1, 0]), 2)
    assert torch.allclose(out[0, 0], torch.tensor([2.0, 0, 0]))
    assert torch.equal(out[0, 0], out[0, 2]) and torch.equal(out[0, 1], pred[0, 1])


def test_image_geometry_adds_the_displacement_term() -> None:
    from toporig_cli.train.losses import geometry_terms

    x = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    faces, edges = torch.tensor([[0, 1, 2]]), torch.tensor([[0, 1], [1, 2], [0, 2]])
    pred = torch.full((1, 3, 3), 0.1)  # a rigid translation: smooth, edge, normal all zero
    g = geometry_terms(pred, x, edges, faces)
    assert float(g.smooth + g.edge + g.normal) == pytest.approx(0.0, abs=1e-9)
    assert il.image_geometry_loss(pred, x, edges, faces).item() == pytest.approx(0.05 * 0.01)


def test_stage2_needs_a_stage1_checkpoint(tmp_path: Path, capsys, monkeypatch) -> None:
    from toporig_cli.cli.app import main

    data = write_synthetic_dataset(tmp_path / "data", identities=3)
    monkeypatch.setattr(sys, "argv", ["toporig", "train", "--data", str(data), "--out",
                                      str(tmp_path / "r"), "--stage", "2"])
    with pytest.raises(SystemExit) as exc:
        main()
    err = capsys.readouterr().err
    assert exc.value.code != 0 and "Traceback" not in err
    assert "stage-1 checkpoint" in err and len(err.strip().splitlines()) == 1


def test_broken_image_pairs_folder_is_one_line(tmp_path: Path, capsys, monkeypatch) -> None:
    from toporig_cli.cli.app import main

    data = write_synthetic_dataset(tmp_path / "data", identities=3)
    pairs = tmp_path / "pairs" / "000000_ict"
    pairs.mkdir(parents=True)
    (pairs / "camera.json").write_text("{not json")
    (pairs / "neutral.png").write_bytes(b"\x89PNG truncated")
    monkeypatch.setattr(sys, "argv", ["toporig", "train", "--data", str(data), "--out",
                                      str(tmp_path / "r"), "--model", "paper", "--stage", "2",
                                      "--init", str(SHIPPED),
                                      "--image-pairs", str(tmp_path / "pairs"), "--epochs", "1"])
    with pytest.raises(SystemExit) as exc:
        main()
    err = capsys.readouterr().err
    assert exc.value.code != 0 and "Traceback" not in err
    assert "camera.json" in err and "unreadable camera" in err


@pytest.fixture(scope="module")
def ict_data(ict_dir, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("s2") / "d"
    res = CliRunner().invoke(app, ["data", "build", "--ict", str(ict_dir), "--out", str(out),
                                   "--identities", "3", "--seed", "3",
                                   "--transfer-error-identities", "0"])
    assert res.exit_code == 0, res.output
    return out


def _train_mesh_with_pairs(ict_data: Path, tmp_path: Path):
    from toporig_cli.data.dataset import DataDir
    from toporig_cli.data.image_pairs import write_rendered_pairs
    from toporig_cli.train.image_targets import mesh_images
    from toporig_cli.train.samples import training_mesh

    data = DataDir(ict_data)
    rec = next(r for r in data.records if r["stream"] == "ict")
    write_rendered_pairs(data, tmp_path / "pairs", [rec])
    sample = data.load(rec)
    mesh = training_mesh(sample, data.controls)
    return mesh, mesh_images(mesh, sample, tmp_path / "pairs" / rec["id"]), tmp_path / "pairs" / rec["id"]


def test_rendered_pairs_give_consistent_targets(ict_data: Path, tmp_path: Path) -> None:
    """Real renders + MediaPipe + DIS flow: the layout is complete, blinks get the synthetic
    closure, and the dense flow agrees with the exact projected motion of the known target."""
    from toporig_cli.controls import BLINKS, EYE_IMAGE_SUPERVISED, LEARNED

    mesh, images, folder = _train_mesh_with_pairs(ict_data, tmp_path)
    names = {p.stem for p in folder.glob("*.png")}
    assert names == {"neutral"} | (set(EYE_IMAGE_SUPERVISED) - set(BLINKS))
    assert json.loads((folder / "camera.json").read_text())["width"] == 512
    assert images is not None and 0.05 < images.eye_width < 0.3
    by_name = {LEARNED[t.row]: t for t in images.targets}
    assert set(by_name) == set(EYE_IMAGE_SUPERVISED)
    blink = by_name["eyeBlink_L"]
    assert (blink.gap[5:] > 0.05).all() and (blink.gap[:5] == 0).all()  # the left eye closes
    squint = by_name["cheekSquint_L"]
    d_cam = torch.from_numpy(mesh.targets[squint.row].astype(np.float32)) @ \
        torch.tensor(images.to_camera, dtype=torch.float32)
    px = squint.pixels
    corners = torch.from_numpy(mesh.faces[images.pixel_face[px]])
    moved = torch.einsum("nk,nkc->nc", torch.tensor(images.pixel_bary[px], dtype=torch.float32),
                         d_cam[corners])
    c0 = torch.tensor(images.pixel_cam[px], dtype=torch.float32)
    true = il.FLOW_SIZE * (il.project(c0 + moved, images.focal) - il.project(c0, images.focal))
    true = true.numpy()
    moving = np.linalg.norm(true, axis=1) > 0.2
    assert moving.sum() > 100
    cos = (true[moving] * squint.flow[moving]).sum() / np.sqrt(
        (true[moving] ** 2).sum() * (squint.flow[moving] ** 2).sum())
    assert cos > 0.7, cos


def test_blink_image_objective_closes_the_eye(ict_data: Path, tmp_path: Path) -> None:
    """Gradient steps on the blink's image objective alone increase its projected closure."""
    from toporig_cli.controls import LEARNED
    from toporig_cli.model.checkpoint import load_weights
    from toporig_cli.model.network import control_vectors

    mesh, images, _ = _train_mesh_with_pairs(ict_data, tmp_path)
    blink = next(t for t in images.targets if LEARNED[t.row] == "eyeBlink_R")
    net, _ = load_weights(SHIPPED)
    net.eval()  # no dropout: a deterministic objective
    z, adj = mesh.features(mesh.inputs.landmarks), mesh.inputs.adjacency
    neutral = torch.from_numpy(mesh.inputs.normalized.astype(np.float32))
    edges, faces = torch.from_numpy(mesh.inputs.edges), torch.from_numpy(mesh.faces)
    opt = torch.optim.Adam(net.parameters(), lr=1e-4)
    c = control_vectors(mesh.controls[[blink.row]])

    def closure_gap() -> float:
        with torch.no_grad():
            d = net(z, adj, c) @ torch.tensor(images.to_camera, dtype=torch.float32)
        e0 = torch.tensor(images.eyelid_cam, dtype=torch.float32)
        e1 = e0 + torch.einsum("nk,nkc->nc", torch.tensor(images.eyelid_bary, dtype=torch.float32),
                               d[0, faces[torch.from_numpy(images.eyelid_face)]])
        pairs = torch.from_numpy(il.PAIR_ROWS[:5])
        g0 = il.lid_gaps(il.project(e0, images.focal), pairs)
        g1 = il.lid_gaps(il.project(e1, images.focal), pairs)
        return float(((g0 - g1) / g0).mean())

    before = closure_gap()
    for _ in range(10):
        loss, items = il.image_objective(net(z, adj, c), images, [blink], neutral, edges, faces)
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = closure_gap()
    print(f"blink closure {before:.3f} -> {after:.3f}")
    assert after > before + 0.1, (before, after)


def test_train_stage2_command(ict_data: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    res = CliRunner().invoke(app, ["train", "--data", str(ict_data), "--out", str(run),
                                   "--model", "paper", "--stage", "2", "--init", str(SHIPPED),
                                   "--epochs", "1",
                                   "--image-meshes", "0", "--threads", "1"])
    assert res.exit_code == 0, res.output
    log = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    assert any("img" in r for r in log) and any("refine" in r for r in log)
    assert (run / "last.safetensors").is_file()
    assert any((run / "image_pairs").glob("*/camera.json"))
