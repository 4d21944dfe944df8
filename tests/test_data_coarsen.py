"""Coarse copies of a data set keep valid samples and carry smooth fields faithfully."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from toporig_cli.data.coarsen import coarsen_arrays, coarsen_dataset
from toporig_cli.data.dataset import DataDir, check_sample

sys.path.insert(0, str(Path(__file__).parent))
from synthetic_data import synthetic_sample, write_synthetic_dataset  # noqa: E402


def test_coarse_sample_is_valid_and_carries_the_field() -> None:
    full = synthetic_sample(np.random.default_rng(0), subdivisions=5)  # 10k vertices
    coarse = coarsen_arrays(full, 2000)
    check_sample(coarse)
    assert 1000 < len(coarse["vertices"]) < 4000
    # The synthetic field is smooth: the coarse deltas match it at the coarse positions.
    v, cv = full["vertices"].astype(float), coarse["vertices"].astype(float)
    nearest = cKDTree(v).query(cv)[1]
    err = np.abs(coarse["deltas"].astype(float) - full["deltas"][:, nearest].astype(float))
    assert err.max() < 0.05 * np.abs(full["deltas"].astype(float)).max()
    assert (coarse["landmark_face"] >= 0).all()


def test_coarsen_dataset_keeps_splits_and_controls(tmp_path: Path) -> None:
    src = write_synthetic_dataset(tmp_path / "full", identities=3)
    coarsen_dataset(src, tmp_path / "lo", lo=300, hi=400)
    full, lo = DataDir(src), DataDir(tmp_path / "lo")
    assert lo.splits == full.splits and lo.controls == full.controls
    assert all(r["num_vertices"] <= 500 for r in lo.records)
    assert lo.load(lo.records[0]).deltas.shape[0] == 45
