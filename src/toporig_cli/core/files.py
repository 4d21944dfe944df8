"""Atomic file writes: a temp file in the target's folder, fsync, then ``os.replace``.

A reader of ``path`` sees either the old file or the complete new one, never a partial write,
and a failed write leaves no temp file behind. Every writer of the project goes through here.
Outputs get the mode ``cp`` would give a new file (0666 less the umask, 0644 under 022).

Interruption: every live temp file, and every output of a run still in progress
(:func:`provisional`), is listed here, so a signal handler can remove them all with
:func:`remove_unfinished` before the process exits.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from toporig_cli.errors import ExportError

_LIVE_TEMPS: set[Path] = set()
_UNFINISHED: dict[Path, tuple[int, int] | None] = {}  # output -> its (inode, mtime) before
_UMASK_LOCK = threading.Lock()


def new_file_mode() -> int:
    """0666 less the process umask (from /proc on Linux; elsewhere set and restored)."""
    with contextlib.suppress(OSError, ValueError, StopIteration):
        status = Path("/proc/self/status").read_text().splitlines()
        mask = int(next(ln for ln in status if ln.startswith("Umask:")).split()[1], 8)
        return 0o666 & ~mask
    with _UMASK_LOCK:
        mask = os.umask(0o022)
        os.umask(mask)
    return 0o666 & ~mask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temp path beside ``path``; on success it replaces ``path`` atomically.

    For libraries that insist on writing to a file name themselves (``np.savez``, images).
    """
    target = Path(path)
    folder = target.parent if str(target.parent) else Path(".")
    if not folder.is_dir():
        raise ExportError(f"{target}: output folder {folder} does not exist")
    while True:  # the name is listed before the file exists: a signal cannot come between
        tmp = folder / f".{target.name}.{secrets.token_hex(4)}.tmp"
        if tmp not in _LIVE_TEMPS and not os.path.lexists(tmp):
            break
    _LIVE_TEMPS.add(tmp)
    mine = False
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        mine = True
        os.fchmod(fd, new_file_mode())  # outputs are for others too
        os.close(fd)
        yield tmp
        os.chmod(tmp, new_file_mode())  # a library may have re-created it (safetensors: 0600)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException as exc:
        if mine or not isinstance(exc, FileExistsError):  # never another writer's file
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
        raise
    finally:
        _LIVE_TEMPS.discard(tmp)


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "wb", **kwargs: Any) -> Iterator[IO[Any]]:
    """Open a temp file beside ``path`` for writing (``"wb"`` or ``"w"``); replace on success."""
    if mode not in ("wb", "w"):
        raise ValueError(f"atomic_open supports modes 'wb' and 'w', not {mode!r}")
    with atomic_path(path) as tmp, open(tmp, mode, **kwargs) as fh:
        yield fh
        fh.flush()


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_open(path, "wb") as fh:
        fh.write(data)


def atomic_write_text(path: str | os.PathLike, text: str, encoding: str = "utf-8") -> None:
    """Write ``text`` to ``path`` atomically."""
    atomic_write_bytes(path, text.encode(encoding))


def _stamp(path: Path) -> tuple[int, int] | None:
    try:
        st = path.stat()
    except OSError:
        return None
    return st.st_ino, st.st_mtime_ns


def _remove_if_written(path: Path, before: tuple[int, int] | None) -> None:
    """Delete ``path`` if it was (re)written since ``before`` was taken."""
    now = _stamp(path)
    if now is not None and now != before:
        with contextlib.suppress(OSError):
            path.unlink()


@contextlib.contextmanager
def provisional(*paths: Path | None) -> Iterator[None]:
    """The outputs of one run: when the block fails or is interrupted, every one of ``paths``
    that the block (re)wrote is deleted, so a failed run leaves nothing behind (an existing
    file the block did not touch stays)."""
    targets = [Path(p) for p in paths if p is not None]
    for p in targets:
        _UNFINISHED[p] = _stamp(p)
    try:
        yield
    except BaseException:
        for p in targets:
            _remove_if_written(p, _UNFINISHED.get(p))
        raise
    finally:
        for p in targets:
            _UNFINISHED.pop(p, None)


def remove_unfinished() -> None:
    """Delete every live temp file and every output of a run in progress (for a signal
    handler that is about to end the process)."""
    for tmp in list(_LIVE_TEMPS):
        with contextlib.suppress(OSError):
            tmp.unlink()
    for path, before in list(_UNFINISHED.items()):
        _remove_if_written(path, before)
