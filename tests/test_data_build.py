"""``toporig data build`` on a handful of identities: valid welded meshes, targets, splits,
resume, and the dataset reader."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from toporig_cli.cli.app import app
from toporig_cli.controls import LEARNED, STREAM2_DROPPED
from toporig_cli.core.weld import WELD_TOLERANCE, merge_coincident
from toporig_cli.data.build import split_of
from toporig_cli.data.dataset import DataDir


@pytest.fixture(scope="module")
def built(ict_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("data") / "d"
    res = CliRunner().invoke(app, ["data", "build", "--ict", str(ict_dir), "--out", str(out),
                                   "--identities", "3", "--seed", "5",
                                   "--transfer-error-identities", "0"])
    assert res.exit_code == 0, res.output
    return out


def test_every_mesh_is_valid_and_welded(built):
    d = DataDir(built)
    assert len(d) == 6 and {r["stream"] for r in d.records} == {"ict", "transfer"}
    for rec in d.records:
        s = d.load(rec)
        v, f = s.vertices.astype(np.float64), s.faces
        assert s.deltas.shape == (len(LEARNED), len(v), 3) and s.deltas.dtype == np.float16
        assert f.dtype == np.int32 and f.min() >= 0 and f.max() == len(v) - 1
        assert np.all((f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2]))
        labels = merge_coincident(v, WELD_TOLERANCE)
        assert len(np.unique(labels)) == len(v), f"{rec['id']}: coincident vertices"
        assert np.isfinite(v).all() and np.isfinite(s.deltas.astype(np.float32)).all()
        assert s.landmarks.shape == (478, 3) and s.landmark_face.shape == (478,)
        ok = s.landmark_face >= 0
        assert ok.sum() > 400 and np.all(s.landmark_face[ok] < len(f))
        # the anchors evaluate to the stored points
        pts = np.einsum("lci,lc->li", v[f[s.landmark_face[ok]]], s.landmark_bary[ok])
        np.testing.assert_allclose(pts, s.landmarks[ok], atol=1e-4 * s.head_height)
        assert abs(np.linalg.norm(s.up) - 1) < 1e-5 and abs(float(s.up @ s.forward)) < 1e-5
        h = v @ s.up.astype(np.float64)
        assert abs((h.max() - h.min()) - s.head_height) < 1e-3 * s.head_height
        # jawOpen moves something by a plausible amount (mm at 240 mm head height)
        jaw = np.linalg.norm(s.deltas[LEARNED.index("jawOpen")].astype(np.float32), axis=1)
        assert 10.0 < jaw.max() * s.mm_scale < 60.0
        dropped = [LEARNED.index(n) for n in STREAM2_DROPPED]
        if s.targets == "transfer":
            assert not s.control_mask[dropped].any()
            assert np.all(s.deltas[dropped] == 0)
        else:  # ICT topology or exactly carried targets: every control supervised
            assert s.control_mask.all()


def test_splits_disjoint_and_stable(built):
    d = DataDir(built)
    sets = [set(d.splits[k]) for k in ("train", "val", "test")]
    assert not (sets[0] & sets[1] or sets[0] & sets[2] or sets[1] & sets[2])
    assert set().union(*sets) == {0, 1, 2}
    splits = [split_of(5, i, 0.1, 0.1) for i in range(2000)]
    assert 0.05 < splits.count("test") / 2000 < 0.15 and 0.05 < splits.count("val") / 2000 < 0.15


def test_resume_skips_and_repairs(built, ict_dir):
    manifest = json.loads((built / "manifest.json").read_text())
    before = {s["id"]: s["sha256"] for s in manifest["samples"]}
    victim = built / manifest["samples"][1]["file"]
    victim.write_bytes(b"corrupt")
    res = CliRunner().invoke(app, ["data", "build", "--ict", str(ict_dir), "--out", str(built),
                                   "--identities", "3", "--seed", "5",
                                   "--transfer-error-identities", "0"])
    assert res.exit_code == 0, res.output
    after = {s["id"]: s["sha256"]
             for s in json.loads((built / "manifest.json").read_text())["samples"]}
    assert after == before  # deterministic rebuild of the corrupted sample, others kept
