"""core/files.py: atomic writes replace whole files and leave nothing behind on failure."""

from __future__ import annotations

import pytest

from toporig_cli.core.files import atomic_open, atomic_path, atomic_write_bytes, atomic_write_text
from toporig_cli.errors import ExportError


def test_replaces_and_leaves_no_temp(tmp_path):
    p = tmp_path / "out.bin"
    atomic_write_bytes(p, b"one")
    atomic_write_bytes(p, b"two")
    atomic_write_text(tmp_path / "t.txt", "héllo")
    assert p.read_bytes() == b"two" and (tmp_path / "t.txt").read_text("utf-8") == "héllo"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["out.bin", "t.txt"]


def test_failure_keeps_old_file(tmp_path):
    p = tmp_path / "out.glb"
    p.write_bytes(b"old")
    with pytest.raises(RuntimeError), atomic_open(p) as fh:
        fh.write(b"partial")
        raise RuntimeError("boom")
    assert p.read_bytes() == b"old"
    assert [x.name for x in tmp_path.iterdir()] == ["out.glb"]


def test_atomic_path_for_libraries(tmp_path):
    import numpy as np

    p = tmp_path / "a.npy"
    with atomic_path(p) as tmp:
        np.save(open(tmp, "wb"), np.arange(3))
    assert np.load(p).tolist() == [0, 1, 2]


def test_missing_folder(tmp_path):
    with pytest.raises(ExportError, match="does not exist"):
        atomic_write_bytes(tmp_path / "nope" / "x.glb", b"")
