"""core/files.py: atomic writes replace whole files and leave nothing behind on failure."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from safetensors.numpy import save_file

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


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_outputs_follow_the_umask(tmp_path, umask, mode):
    """mkstemp makes 0600; an output must be readable the way ``cp`` would make it."""
    old = os.umask(umask)
    try:
        atomic_write_bytes(tmp_path / "out.glb", b"x")
        with atomic_path(tmp_path / "lib.npy") as tmp:
            tmp.write_bytes(b"y")
        with atomic_path(tmp_path / "w.safetensors") as tmp:  # safetensors re-creates it 0600
            save_file({"w": np.zeros(2, np.float32)}, str(tmp))
    finally:
        os.umask(old)
    assert (tmp_path / "out.glb").stat().st_mode & 0o777 == mode
    assert (tmp_path / "lib.npy").stat().st_mode & 0o777 == mode
    assert (tmp_path / "w.safetensors").stat().st_mode & 0o777 == mode


def test_provisional_outputs_go_when_the_run_fails(tmp_path):
    """A failed run deletes what it wrote, but not an older file it never touched."""
    from toporig_cli.core.files import provisional

    old, new = tmp_path / "old.png", tmp_path / "new.glb"
    old.write_bytes(b"keep me")
    with pytest.raises(RuntimeError), provisional(new, old):
        atomic_write_bytes(new, b"partial run")
        raise RuntimeError("landmarks failed")
    assert not new.exists() and old.read_bytes() == b"keep me"
    with provisional(new):
        atomic_write_bytes(new, b"done")
    assert new.read_bytes() == b"done"


def test_remove_unfinished_takes_temp_files_and_running_outputs(tmp_path):
    """What a signal handler calls before the process exits."""
    from toporig_cli.core.files import provisional, remove_unfinished

    out = tmp_path / "out.glb"
    with pytest.raises(FileNotFoundError), provisional(out):
        atomic_write_bytes(out, b"written, not yet validated")
        with atomic_open(tmp_path / "other.bin") as fh:
            fh.write(b"half")
            remove_unfinished()
            assert list(tmp_path.iterdir()) == []
    assert list(tmp_path.iterdir()) == []  # a writer that goes on fails, leaving nothing


def test_a_signal_as_the_temp_file_appears_leaves_nothing(tmp_path, monkeypatch):
    """The temp name is listed before the file exists, so a signal that lands the moment the
    file is created (here: an interrupt raised right after ``os.open``) still removes it; and a
    name someone else created meanwhile is never deleted."""
    import toporig_cli.core.files as files

    real_open = os.open
    listed = []

    def open_then_interrupt(path, flags, mode=0o777):
        listed.append(Path(path) in files._LIVE_TEMPS)
        os.close(real_open(path, flags, mode))
        raise KeyboardInterrupt

    monkeypatch.setattr(files.os, "open", open_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        atomic_write_bytes(tmp_path / "out.glb", b"x")
    assert listed == [True] and os.listdir(tmp_path) == []

    def someone_else_made_it(path, flags, mode=0o777):
        Path(path).write_bytes(b"theirs")
        raise FileExistsError(path)

    monkeypatch.setattr(files.os, "open", someone_else_made_it)
    with pytest.raises(FileExistsError):
        atomic_write_bytes(tmp_path / "out.glb", b"x")
    (theirs,) = tmp_path.iterdir()
    assert theirs.read_bytes() == b"theirs"
