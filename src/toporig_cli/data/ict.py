"""Where ICT FaceKit lives (``--ict PATH``, ``TOPORIG_ICT``, or the user cache) and its loader."""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tarfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from platformdirs import user_cache_dir

from toporig_cli.controls import ICT_NAMES
from toporig_cli.core.files import atomic_open
from toporig_cli.errors import DataError

log = logging.getLogger(__name__)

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


# ---------------------------------------------------------------------------------------------
# The loader

CACHE_VERSION = 1
NUM_VERTICES = 26719

RANGES: dict[str, tuple[int, int]] = {
    "face": (0, 9408),
    "narrow_face": (0, 6705),
    "head_neck": (9409, 11247),
    "mouth_socket": (11248, 13293),
    "eye_sockets": (13294, 14061),
    "gums_tongue": (14062, 17038),
    "teeth": (17039, 21450),
    "eyeballs": (21451, 24590),
    "eye_extras": (24591, 25350),
    "eyelashes": (25351, 26718),
}
"""Named 0-based inclusive vertex ranges of the ICT FaceKit model (upstream README)."""


@dataclass
class ICTModel:
    """ICT FaceKit in memory (V = 26719, P = 26384 polygons, F triangles, K = 53, I = 100).

    Attributes:
        neutral: (V, 3) float64 neutral template in centimetres, OBJ ``v`` order (Y up, +Z face).
        polygons: (P, 4) int64 polygon vertex ids, -1 padding for triangles.
        triangles: (F, 3) int64 fan triangulation of ``polygons`` (polygon order).
        triangle_polygon: (F,) int64 polygon each triangle came from.
        uv: (T, 2) float64 texture coordinates; polygon_uv: (P, 4) int64 uv ids (-1 padding).
        expressions: (K, V, 3) float32 deltas in ``controls.ICT_NAMES`` order.
        identity_modes: (I, V, 3) float32, mode k = identityK - neutral.
        ranges: named 0-based inclusive vertex ranges (see ``RANGES``).
        landmarks68: (68,) int64 Multi-PIE landmark vertex ids.
        source: the FaceXModel folder it was read from.
    """

    neutral: np.ndarray
    polygons: np.ndarray
    triangles: np.ndarray
    triangle_polygon: np.ndarray
    uv: np.ndarray
    polygon_uv: np.ndarray
    expressions: np.ndarray
    identity_modes: np.ndarray
    ranges: dict[str, tuple[int, int]]
    landmarks68: np.ndarray
    source: Path | None = None

    @property
    def num_vertices(self) -> int:
        return int(self.neutral.shape[0])

    def part_mask(self, *names: str) -> np.ndarray:
        """(V,) bool: vertices inside any of the named ranges."""
        mask = np.zeros(self.num_vertices, bool)
        for name in names:
            if name not in self.ranges:
                raise KeyError(f"unknown ICT part {name!r}; known: {', '.join(self.ranges)}")
            lo, hi = self.ranges[name]
            mask[lo:hi + 1] = True
        return mask

    def expression(self, name: str) -> np.ndarray:
        """(V, 3) float32 delta of one control by ICT name."""
        return self.expressions[ICT_NAMES.index(name)]


def read_obj_vertices(path: Path) -> np.ndarray:
    """(N, 3) float64 positions of every ``v`` line of an OBJ, in file order (vectorized)."""
    data = Path(path).read_bytes()
    lines = data.split(b"\n")
    vlines = [ln for ln in lines if ln.startswith(b"v ")]
    if not vlines:
        raise DataError(f"{path}: no vertex lines")
    tokens = b" ".join(vlines).split()
    try:
        values = np.array(tokens, dtype=object)
        values = values[values != b"v"].astype(np.float64)
    except ValueError as exc:
        raise DataError(f"{path}: malformed vertex line ({exc})") from None
    if values.size != 3 * len(vlines):
        raise DataError(f"{path}: expected 3 coordinates per vertex line, found "
                        f"{values.size} numbers on {len(vlines)} lines")
    return values.reshape(-1, 3)


def read_obj_polygons(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Faces and uvs of an OBJ with triangles and quads.

    Returns (P, 4) int64 vertex ids and (P, 4) int64 uv ids (0-based, -1 padding) and
    (T, 2) float64 uvs.
    """
    lines = Path(path).read_bytes().split(b"\n")
    flines = [ln.split()[1:] for ln in lines if ln.startswith(b"f ")]
    vt = [ln.split()[1:3] for ln in lines if ln.startswith(b"vt ")]
    counts = np.array([len(f) for f in flines])
    if len(flines) == 0 or counts.min() < 3 or counts.max() > 4:
        raise DataError(f"{path}: expected triangle and quad faces only")
    flat = b" ".join(b" ".join(f) for f in flines).replace(b"/", b" ").split()
    per = len(flat) // int(counts.sum())
    idx = np.array(flat, dtype=np.int64).reshape(-1, per)  # corner rows: v[/vt[/vn]]
    corner_face = np.repeat(np.arange(len(flines)), counts)
    corner_slot = np.arange(len(idx)) - np.repeat(np.cumsum(counts) - counts, counts)
    polys = np.full((len(flines), 4), -1, np.int64)
    puv = np.full((len(flines), 4), -1, np.int64)
    polys[corner_face, corner_slot] = idx[:, 0] - 1
    if per >= 2:
        puv[corner_face, corner_slot] = idx[:, 1] - 1
    uv = np.array(b" ".join(b" ".join(t) for t in vt).split(), dtype=np.float64).reshape(-1, 2) \
        if vt else np.zeros((0, 2))
    return polys, puv, uv


def fan_triangulate(polygons: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(P, 4) polygons (-1 padded) -> (F, 3) int64 triangles and (F,) source polygon ids."""
    first = polygons[:, [0, 1, 2]]
    quad = polygons[:, 3] >= 0
    second = polygons[quad][:, [0, 2, 3]]
    tris = np.concatenate([first, second])
    src = np.concatenate([np.arange(len(polygons)), np.nonzero(quad)[0]])
    order = np.argsort(src, kind="stable")
    return tris[order].astype(np.int64), src[order].astype(np.int64)


def _folder_key(folder: Path) -> str:
    h = hashlib.sha256(f"ict-cache/{CACHE_VERSION}".encode())
    for p in sorted(folder.iterdir()):
        if p.is_file():
            st = p.stat()
            h.update(f"{p.name}:{st.st_size}:{int(st.st_mtime)}\n".encode())
    return h.hexdigest()[:20]


def _build_arrays(folder: Path) -> dict[str, np.ndarray]:
    meta = json.loads((folder / "vertex_indices.json").read_text())
    names = tuple(meta["expressions"])
    if names != ICT_NAMES:
        raise DataError(f"{folder}/vertex_indices.json: expression list differs from the "
                        "controls vocabulary")
    neutral = read_obj_vertices(folder / "generic_neutral_mesh.obj")
    if len(neutral) != NUM_VERTICES:
        raise DataError(f"{folder}/generic_neutral_mesh.obj: expected {NUM_VERTICES} vertices, "
                        f"found {len(neutral)}")
    polys, puv, uv = read_obj_polygons(folder / "generic_neutral_mesh.obj")

    def deltas(files: list[Path]) -> np.ndarray:
        out = np.empty((len(files), NUM_VERTICES, 3), np.float32)
        for i, f in enumerate(files):
            if not f.is_file():
                raise DataError(f"{f}: missing ICT FaceKit file")
            v = read_obj_vertices(f)
            if v.shape != neutral.shape:
                raise DataError(f"{f}: expected {NUM_VERTICES} vertices, found {len(v)}")
            out[i] = v - neutral
        return out

    expressions = deltas([folder / f"{n}.obj" for n in names])
    id_files = sorted(folder.glob("identity[0-9][0-9][0-9].obj"))
    if not id_files:
        raise DataError(f"{folder}: no identityNNN.obj files")
    identity = deltas(id_files)
    return {
        "neutral": neutral, "polygons": polys, "polygon_uv": puv, "uv": uv,
        "expressions": expressions, "identity_modes": identity,
        "landmarks68": np.asarray(meta["idx_to_landmark_verts"], np.int64),
    }


def load_ict(path: str | os.PathLike | None = None) -> ICTModel:
    """Load ICT FaceKit, building a compact ``.npz`` cache under ``cache_root()`` once.

    The cache is keyed by the folder's file names, sizes and mtimes; a corrupt cache entry is
    rebuilt (and logged).
    """
    folder = find_ict(path)
    cache_dir = cache_root() / "ict-cache"
    cache = cache_dir / f"ict-{_folder_key(folder)}.npz"
    arrays: dict[str, np.ndarray] | None = None
    if cache.is_file():
        try:
            with np.load(cache, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
            if arrays["neutral"].shape != (NUM_VERTICES, 3):
                raise ValueError("bad neutral shape")
        except (OSError, ValueError, KeyError) as exc:
            log.warning("ICT cache %s unreadable (%s); rebuilding", cache, exc)
            arrays = None
    if arrays is None:
        log.info("building ICT cache %s", cache)
        arrays = _build_arrays(folder)
        cache_dir.mkdir(parents=True, exist_ok=True)
        with atomic_open(cache, "wb") as fh:
            np.savez(fh, **arrays)
    tris, tri_poly = fan_triangulate(arrays["polygons"])
    return ICTModel(
        neutral=arrays["neutral"].astype(np.float64), polygons=arrays["polygons"],
        triangles=tris, triangle_polygon=tri_poly, uv=arrays["uv"],
        polygon_uv=arrays["polygon_uv"], expressions=arrays["expressions"],
        identity_modes=arrays["identity_modes"], ranges=dict(RANGES),
        landmarks68=arrays["landmarks68"], source=folder)
