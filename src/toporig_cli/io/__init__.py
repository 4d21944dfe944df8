"""Mesh readers, registered by suffix, all producing :class:`toporig_cli.core.asset.Asset`.

``load_asset(path)`` picks the reader from the suffix (``.obj``, ``.ply``, ``.gltf``,
``.glb``), refuses files over :data:`MAX_INPUT_BYTES`, and checks the result: no empty mesh,
no point cloud, finite coordinates, face indices in range, not every face degenerate.
Readers never reorder, merge or drop vertices (see each module for its conventions).
"""

from __future__ import annotations

import logging
import os
import warnings
from collections.abc import Callable
from pathlib import Path
from urllib.parse import unquote

import numpy as np

from toporig_cli.core.asset import Asset
from toporig_cli.errors import InputError, MeshFormatError

log = logging.getLogger(__name__)

MAX_INPUT_BYTES = 2 * 1024**3
"""Largest file (mesh, buffer or texture) a reader accepts: 2 GiB. Override with the
``TOPORIG_MAX_INPUT_BYTES`` environment variable (bytes) or ``load_asset(max_bytes=...)``."""

FLOAT32_MAX = float(np.finfo(np.float32).max)
"""Outputs are float32: a coordinate beyond this overflows and is refused at load time."""

DEGENERATE_AREA = 1e-14
"""A triangle is degenerate when it repeats a vertex or its area is below this fraction of the
squared bounding-box diagonal."""


def max_input_bytes() -> int:
    """The size limit in force: ``$TOPORIG_MAX_INPUT_BYTES`` if set, else MAX_INPUT_BYTES."""
    env = os.environ.get("TOPORIG_MAX_INPUT_BYTES")
    if env:
        try:
            return int(env)
        except ValueError:
            raise InputError(f"TOPORIG_MAX_INPUT_BYTES={env!r} is not a whole number of bytes") \
                from None
    return MAX_INPUT_BYTES


def check_file(path: Path, max_bytes: int, what: str = "file") -> None:
    """Refuse a file that is missing, not a regular file, or larger than ``max_bytes``."""
    if not path.exists():
        raise InputError(f"{path}: {what} not found")
    if not path.is_file():
        raise InputError(f"{path}: {what} is not a regular file")
    size = path.stat().st_size
    if size > max_bytes:
        raise InputError(f"{path}: {what} is {size:,} bytes, over the {max_bytes:,}-byte limit "
                         "(set TOPORIG_MAX_INPUT_BYTES to raise it)")


def read_file_limited(path: Path, max_bytes: int, what: str = "file") -> bytes:
    """Read a whole file after :func:`check_file`."""
    check_file(path, max_bytes, what)
    try:
        return path.read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot read {what}: {exc.strerror or exc}") from None


def resolve_inside(folder: Path, uri: str, source: Path, what: str = "uri") -> Path:
    """Resolve a relative reference from ``source`` (in ``folder``); refuse one that leaves
    the folder (``../``, absolute paths, symlinks pointing out)."""
    rel = unquote(uri.replace("\\", "/"))
    base = folder.resolve()
    target = (base / rel).resolve()
    if target != base and base not in target.parents:
        raise InputError(f"{source}: {what} {uri!r} points outside the file's folder {folder}; "
                         "refusing to read it")
    return target


READERS: dict[str, str] = {".obj": "obj:load_obj", ".ply": "ply:load_ply",
                           ".gltf": "gltf:load_gltf", ".glb": "gltf:load_gltf"}
"""Suffix -> ``module:function`` in this package; each reader is ``(path, max_bytes) -> Asset``."""

SUFFIXES = tuple(READERS)


def reader_for(suffix: str) -> Callable[[Path, int], Asset]:
    """The reader registered for a (lower-case) suffix."""
    import importlib

    module, func = READERS[suffix].split(":")
    return getattr(importlib.import_module(f"toporig_cli.io.{module}"), func)


def load_asset(path: str | os.PathLike, max_bytes: int | None = None) -> Asset:
    """Read a mesh file into an Asset and check it (see the module docstring).

    Raises:
        InputError: missing file, unknown suffix, over the size limit, hostile uri.
        MeshFormatError: corrupt/truncated file, empty mesh, point cloud, NaN/inf, bad indices,
            every face degenerate.
        UnsupportedFeature: valid input this tool cannot use (e.g. Draco compression).
    """
    p = Path(path)
    limit = max_input_bytes() if max_bytes is None else int(max_bytes)
    suffix = p.suffix.lower()
    if suffix not in READERS:
        if not p.exists():
            raise InputError(f"{p}: file not found")
        raise InputError(f"{p}: unknown extension {p.suffix or '(none)'!r}; "
                         f"expected one of {', '.join(SUFFIXES)}")
    check_file(p, limit)
    with warnings.catch_warnings(), np.errstate(all="raise"):
        warnings.simplefilter("error", RuntimeWarning)  # bad numbers are the data's fault
        try:
            asset = reader_for(suffix)(p, limit)
            check_asset(asset)
        except (FloatingPointError, RuntimeWarning) as exc:
            raise MeshFormatError(f"{p}: numbers out of range while reading ({exc}); the file "
                                  "is corrupt or holds values float32 cannot represent") from None
        except RecursionError:
            raise MeshFormatError(f"{p}: structure nested too deeply to read") from None
        except (OverflowError, ValueError, IndexError, KeyError, TypeError) as exc:
            # A reader met data it did not foresee: still the file's fault, still one line.
            raise MeshFormatError(f"{p}: malformed {suffix[1:].upper()} file "
                                  f"({type(exc).__name__}: {exc})") from None
    return asset


def check_asset(asset: Asset) -> None:
    """Refuse meshes geometry cannot run on; record partly degenerate ones in ``asset.meta``."""
    path = asset.path
    if not asset.primitives or asset.num_vertices == 0:
        raise MeshFormatError(f"{path}: the mesh is empty (no vertices)")
    if asset.num_triangles == 0:
        raise MeshFormatError(f"{path}: {asset.num_vertices} vertices but no faces "
                              "(a point cloud, not a mesh)")
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for i, prim in enumerate(asset.primitives):
        where = f"{path}: primitive {i} ({prim.name or 'unnamed'})"
        pos = prim.positions
        if pos.ndim != 2 or pos.shape[1] != 3:
            raise MeshFormatError(f"{where}: positions have shape {pos.shape}, expected (N, 3)")
        _check_float32(pos, f"{where}: positions", "vertices have NaN/inf coordinates")
        for name in ("uv", "normals", "colors"):
            arr = getattr(prim, name)
            if arr is not None:
                _check_float32(arr, f"{where}: {name}", f"{name} entries hold NaN/inf values")
        if not np.isfinite(prim.world).all():
            raise MeshFormatError(f"{where}: its node transform holds NaN/inf values")
        tri = prim.triangles
        if len(tri) and (tri.min() < 0 or tri.max() >= len(pos)):
            k = int(np.argmax((tri < 0).any(1) | (tri >= len(pos)).any(1)))
            raise MeshFormatError(f"{where}: face {k} uses vertex index {tri[k].tolist()} but "
                                  f"there are only {len(pos)} vertices")
        if len(pos):
            world = prim.world_positions()
            _check_float32(world, f"{where}: positions after its node transform",
                           "vertices leave the float range")
            lo, hi = np.minimum(lo, world.min(0)), np.maximum(hi, world.max(0))
    diag2 = float(np.sum((hi - lo) ** 2))
    degenerate = 0
    for prim in asset.primitives:
        degenerate += int(degenerate_faces(prim.world_positions(), prim.triangles, diag2).sum())
    asset.meta["degenerate_faces"] = degenerate
    if degenerate == asset.num_triangles:
        raise MeshFormatError(f"{path}: all {degenerate} faces are degenerate (zero area)")
    if degenerate:
        log.warning("%s: %d of %d faces are degenerate; they are kept in the file but dropped "
                    "from the welded view", path, degenerate, asset.num_triangles)


def _check_float32(arr: np.ndarray, where: str, nonfinite: str) -> None:
    """Refuse NaN/inf, and values that overflow the float32 every output holds."""
    bad = ~np.isfinite(arr).reshape(len(arr), -1).all(axis=1)
    if bad.any():
        raise MeshFormatError(f"{where}: {int(bad.sum())} {nonfinite} "
                              f"(first: vertex {int(np.argmax(bad))})")
    big = (np.abs(arr) > FLOAT32_MAX).reshape(len(arr), -1).any(axis=1)
    if big.any():
        k = int(np.argmax(big))
        raise MeshFormatError(f"{where}: vertex {k} holds {float(np.abs(arr[k]).max()):.3g}, "
                              f"beyond float32's {FLOAT32_MAX:.3g} (the output cannot hold it)")


def degenerate_faces(points: np.ndarray, triangles: np.ndarray, diag2: float) -> np.ndarray:
    """(F,) bool: triangle repeats a vertex or has area below DEGENERATE_AREA * diag2."""
    if len(triangles) == 0:
        return np.zeros(0, bool)
    a, b, c = (points[triangles[:, i]] for i in range(3))
    area2 = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    repeat = ((triangles[:, 0] == triangles[:, 1]) | (triangles[:, 1] == triangles[:, 2])
              | (triangles[:, 0] == triangles[:, 2]))
    return repeat | (area2 <= 2 * DEGENERATE_AREA * max(diag2, 1e-300))


__all__ = ["MAX_INPUT_BYTES", "SUFFIXES", "check_asset", "load_asset", "max_input_bytes",
           "read_file_limited", "resolve_inside", "check_file"]
