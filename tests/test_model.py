"""The network, its features and the App. B losses."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from toporig_cli.features.landmark_features import FEATURE_DIM, vertex_features
from toporig_cli.model.inputs import mesh_inputs
from toporig_cli.model.network import NetworkConfig, TopoRigNet
from toporig_cli.train import losses

sys.path.insert(0, str(Path(__file__).parent))
from synthetic_data import synthetic_sample, write_synthetic_dataset  # noqa: E402

SMALL = NetworkConfig(width=16, global_width=16, cond_width=16)


def _mesh(seed: int = 0):
    s = synthetic_sample(np.random.default_rng(seed), subdivisions=3)
    return s["vertices"].astype(np.float64), s["faces"].astype(np.int64), s["landmarks"]


def test_feature_is_58_dim() -> None:
    v, f, lmk = _mesh()
    inp = mesh_inputs(v, f, lmk)
    assert FEATURE_DIM == 58
    assert inp.z.shape == (len(v), 58)
    assert torch.isfinite(inp.z).all()
    # Without landmarks the size stays the same and the landmark block is zero.
    z = vertex_features(inp.normalized, np.zeros_like(inp.normalized), None)
    assert z.shape == (len(v), 58) and not z[:, 6:46].any()


def test_zero_initialized_network_reproduces_neutral() -> None:
    v, f, lmk = _mesh()
    inp = mesh_inputs(v, f, lmk)
    out = TopoRigNet(SMALL).eval()(inp.z, inp.adjacency, torch.eye(53)[:5])
    assert out.shape == (5, len(v), 3)
    assert torch.count_nonzero(out) == 0


def test_permuting_vertices_permutes_output() -> None:
    v, f, lmk = _mesh()
    torch.manual_seed(0)
    net = TopoRigNet(SMALL)
    for p in net.parameters():  # leave the zero init behind so the output is informative
        torch.nn.init.normal_(p, std=0.3)
    net.eval()
    perm = np.random.default_rng(1).permutation(len(v))
    inverse = np.argsort(perm)
    a = mesh_inputs(v, f, lmk)
    b = mesh_inputs(v[perm], inverse[f], lmk)
    c = torch.eye(53)[[0, 26]]
    with torch.no_grad():
        out_a, out_b = net(a.z, a.adjacency, c), net(b.z, b.adjacency, c)
    assert out_a.abs().max() > 1e-3
    torch.testing.assert_close(out_b, out_a[:, perm], atol=1e-4, rtol=1e-4)


def test_rotated_head_gives_rotated_displacements() -> None:
    """The canonical frame makes predictions follow the head's orientation."""
    v, f, lmk = _mesh()
    lmk = lmk + np.random.default_rng(2).normal(0, 0.05, lmk.shape)  # no nearest-landmark ties
    rot = trimesh.transformations.rotation_matrix(1.1, [1, 2, 3])[:3, :3]
    torch.manual_seed(0)
    net = TopoRigNet(SMALL)
    for p in net.parameters():
        torch.nn.init.normal_(p, std=0.3)
    net.eval()
    a = mesh_inputs(v, f, lmk)
    b = mesh_inputs(v @ rot.T, f, lmk @ rot.T, up=rot @ [0, 1, 0], forward=rot @ [0, 0, 1])
    c = torch.eye(53)[[3]]
    with torch.no_grad():
        da = a.to_world(net(a.z, a.adjacency, c).numpy())
        db = b.to_world(net(b.z, b.adjacency, c).numpy())
    np.testing.assert_allclose(db, da @ rot.T, atol=1e-4)


def test_vertex_loss_hand_computed() -> None:
    target = torch.tensor([[[0.0, 0, 0], [0.01, 0, 0], [0.0, 0.02, 0]]])
    pred = torch.tensor([[[0.001, 0, 0], [0.0, 0, 0], [0.0, 0.02, 0.003]]])
    # active: vertices 1, 2 (|d| >= 1e-3); inactive: vertex 0.
    e_active = (0.01 + 0.003) / (3 * 2)
    e_inactive = 0.001 / 3
    mean_active = (0.01 + 0.02) / 2
    expected = 0.5 * (e_active + e_inactive) / mean_active
    assert losses.vertex_loss(pred, target).item() == pytest.approx(expected, rel=1e-5)
    # No active vertex: only the inactive term, normalized by the 1e-3 floor.
    zero = torch.zeros_like(target)
    assert losses.vertex_loss(pred, zero).item() == pytest.approx(
        (0.001 + 0.023) / 9 / 1e-3, rel=1e-5)


def test_geometry_terms_hand_computed() -> None:
    neutral = torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [0.0, 1, 0]])
    faces = torch.tensor([[0, 1, 2]])
    edges = torch.tensor([[0, 1], [0, 2], [1, 2]])
    pred = torch.tensor([[[0.0, 0, 0], [1.0, 0, 0], [0.0, 0, 0]]])  # stretch edge 0-1 to 2
    g = losses.geometry_terms(pred, neutral, edges, faces)
    assert g.smooth.item() == pytest.approx((1 + 0 + 1) / 3 / 3)
    rest = np.array([1, 1, np.sqrt(2)])
    new = np.array([2, 1, np.sqrt(5)])
    assert g.edge.item() == pytest.approx(float(np.mean(((new - rest) / rest) ** 2)), rel=1e-5)
    assert g.normal.item() == pytest.approx(0.0, abs=1e-6)  # still in the z = 0 plane
    assert g.mag.item() == pytest.approx((1 - 0.12) ** 2 / 3, rel=1e-5)
    flipped = torch.tensor([[[0.0, 0, 0], [-2.0, 0, 0], [0.0, 0, 0]]])  # turns the face over
    assert losses.geometry_terms(flipped, neutral, edges, faces).normal.item() == pytest.approx(2.0)


def test_mesh_loss_landmark_terms_and_adaptive_weight() -> None:
    target = torch.zeros(1, 4, 3)
    target[0, 1, 0] = 0.05
    pred = torch.zeros(1, 4, 3)
    lmk = torch.tensor([1, 3])
    out = losses.mesh_loss(pred, target, torch.rand(4, 3), torch.tensor([[0, 1]]),
                           torch.tensor([[0, 1, 2]]), lmk)
    assert out.lmk.item() == pytest.approx(0.05 / 6)  # E(K) over both landmark vertices
    assert out.active.item() == pytest.approx(0.05 / 3)  # only landmark 1 is active
    lam = min(20.0, 5 * out.vtx.item() / out.active.item())
    expected = out.vtx.item() + 5 * out.lmk.item() + lam * out.active.item() + out.geom.item()
    assert out.total.item() == pytest.approx(expected, rel=1e-5)


def test_tiny_overfit_reduces_vertex_loss_tenfold(tmp_path: Path) -> None:
    from toporig_cli.data.dataset import DataDir
    from toporig_cli.train.loop import TrainConfig, load_split, mesh_step_loss

    data = write_synthetic_dataset(tmp_path / "data", identities=3)
    cfg = TrainConfig(data=data, out=tmp_path / "run", model="paper")  # no prior to compute
    mesh = load_split(cfg, DataDir(data), "train")[0]
    torch.manual_seed(0)
    net = TopoRigNet(NetworkConfig(width=32, global_width=32, cond_width=32, dropout=0.0))
    opt = torch.optim.AdamW(net.parameters(), lr=5e-4, weight_decay=0.0)
    rows = np.arange(4)
    first = last = None
    for _ in range(800):
        # A fixed generator seed keeps landmark dropout off on every step.
        loss, items = mesh_step_loss(net, mesh, rows, np.random.default_rng(10**6), cfg)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()
        first = items["vtx"] if first is None else first
        last = items["vtx"]
        if last < first / 10:
            break
    assert last < first / 10, (first, last)


def test_train_command_writes_weights_and_resumes(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from toporig_cli.cli.app import app
    from toporig_cli.model.checkpoint import load_weights

    data = write_synthetic_dataset(tmp_path / "data", identities=4)
    run = tmp_path / "run"
    # the paper's network: no prior to compute (test_prior trains the default --model toporig)
    args = ["train", "--data", str(data), "--out", str(run), "--model", "paper", "--epochs", "2",
            "--width", "16"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    net, meta = load_weights(run / "best.safetensors")
    assert meta["val"]["all"]["zero"]["pairs"] > 0 and len(meta["controls"]) == 45
    state = json.loads((run / "state.json").read_text())
    assert state["step"] == 8  # 2 identities x 2 streams, 2 epochs
    result = CliRunner().invoke(app, [*args[:7], "--epochs", "3", "--width", "16", "--resume"])
    assert result.exit_code == 0, result.output
    assert json.loads((run / "state.json").read_text())["step"] == 12


def test_ddp_two_gloo_processes_on_cpu(tmp_path: Path) -> None:
    """`torchrun --nproc-per-node 2 toporig train ...` trains with DDP (gloo) and nothing more."""
    import shutil
    import socket
    import subprocess

    toporig = shutil.which("toporig")
    if toporig is None:
        pytest.skip("the toporig console script is not installed")
    data = write_synthetic_dataset(tmp_path / "data", identities=6)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2",
           "--master-addr", "127.0.0.1", "--master-port", str(port), toporig, "train",
           "--data", str(data), "--out", str(tmp_path / "run"), "--model", "paper", "--epochs", "2",
           "--width", "16", "--threads", "1"]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stderr[-2000:]
    state = json.loads((tmp_path / "run" / "state.json").read_text())
    assert state["step"] == 8  # 8 training meshes over 2 ranks, 2 epochs
    assert (tmp_path / "run" / "best.safetensors").is_file()
