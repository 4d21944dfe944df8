"""Where ICT FaceKit lives: ``--ict PATH``, ``TOPORIG_ICT``, or the user cache."""

from __future__ import annotations

import os
import tarfile
from pathlib import Path

from platformdirs import user_cache_dir

from toporig_cli.errors import DataError

ARCHIVE_NAME = "FaceXModel.tar.xz"


def cache_root() -> Path:
    """The per-user cache directory (``TOPORIG_CACHE`` overrides it)."""
    return Path(os.environ.get("TOPORIG_CACHE") or user_cache_dir("toporig"))


def find_ict(path: str | os.PathLike | None = None) -> Path:
    """Return the ``FaceXModel`` folder, unpacking ``FaceXModel.tar.xz`` into the cache if a
    folder holding the archive is given (as ``../shared/ict-facekit`` is).

    Search order: ``path``, ``$TOPORIG_ICT``, ``<cache>/FaceXModel``.
    """
    candidates = [Path(p) for p in (path, os.environ.get("TOPORIG_ICT")) if p]
    candidates.append(cache_root() / "FaceXModel")
    for cand in candidates:
        for folder in (cand, cand / "FaceXModel"):
            if (folder / "generic_neutral_mesh.obj").is_file():
                return folder
        archive = cand if cand.name == ARCHIVE_NAME else cand / ARCHIVE_NAME
        if archive.is_file():
            return _unpack(archive)
    tried = ", ".join(str(c) for c in candidates)
    raise DataError(f"ICT FaceKit not found (tried {tried}); pass --ict PATH or set TOPORIG_ICT "
                    "to the FaceXModel folder or to the folder holding FaceXModel.tar.xz")


def _unpack(archive: Path) -> Path:
    dest = cache_root()
    target = dest / "FaceXModel"
    if (target / "generic_neutral_mesh.obj").is_file():
        return target
    dest.mkdir(parents=True, exist_ok=True)
    with tarfile.open(archive, "r:xz") as tar:
        tar.extractall(dest, filter="data")
    if not (target / "generic_neutral_mesh.obj").is_file():
        raise DataError(f"{archive} did not unpack to a FaceXModel folder")
    return target
