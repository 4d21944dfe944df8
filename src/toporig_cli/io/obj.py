"""Wavefront OBJ (+ MTL + textures) reader. Vectorized: regex over the text, numpy after.

Conventions (N vertices of a primitive, C face corners):
- One :class:`Primitive` per material (``usemtl``), in order of first use; faces before any
  ``usemtl`` form a primitive of their own. Groups/objects (``g``/``o``) only name primitives.
- A primitive's vertices are its unique ``(v, vt, vn)`` corner tuples in order of first
  appearance; ``Primitive.source_index`` holds the 0-based OBJ ``v`` index of each, so the
  OBJ's own vertex ids are never lost. Vertices no face uses appear in no primitive.
- Polygons are fan-triangulated in file order: (v0, vi, vi+1) for i = 1..n-2.
- Texture v is flipped to the glTF convention: ``uv = (vt_u, 1 - vt_v)``.
- Negative (relative) indices are resolved; a ``v`` index of 0 or past the end is an error.
- Tolerated, with one warning line each: ``vt``/``vn`` indices the file does not define (those
  corners lose their UV/normal, positions are kept), polygons repeating a vertex in a row (the
  repeat is dropped; a polygon left with under 3 vertices is removed), backslash line continuations.
- ``mtllib``/``map_Kd`` paths are relative to the OBJ's folder; paths leaving it are refused.
  A missing .mtl or texture is a warning, not an error (the geometry is still usable).
"""

from __future__ import annotations

import io as _io
import logging
import re
import warnings
from pathlib import Path

import numpy as np

from toporig_cli.core.asset import Asset, Material, Primitive
from toporig_cli.errors import InputError, MeshFormatError
from toporig_cli.io import read_file_limited, resolve_inside

log = logging.getLogger(__name__)

_CORNER = re.compile(r"-?\d+(?:/(?:-?\d+)?(?:/-?\d+)?)?")
_CONTINUATION = re.compile(r"\\[ \t]*\r?\n")
_HUGE_INDEX = re.compile(r"\d{19,}")  # past int64
_STATEMENT = re.compile(r"^[ \t]*([A-Za-z_]+)[ \t]*([^#\r\n]*)", re.M)


def _decode(data: bytes, path: Path) -> str:
    if b"\x00" in data[:4096]:
        raise MeshFormatError(f"{path}: not a text OBJ file (binary data found)")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        text = data.decode("latin-1")
    return _CONTINUATION.sub(" ", text)


def _line_of(text: str, key: str, k: int) -> int:
    """1-based line number of the k-th statement ``key`` (only used to word errors)."""
    seen = -1
    for lineno, line in enumerate(text.splitlines(), 1):
        parts = line.split(None, 1)
        if parts and parts[0] == key:
            seen += 1
            if seen == k:
                return lineno
    return 0


def _fromstring(text: str, dtype: type) -> np.ndarray | None:
    """Whitespace-separated numbers -> 1-D array in one C call; None if any token fails."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy warns (does not raise) on unparsable data
        try:
            return np.fromstring(text, dtype=dtype, sep=" ")
        except (DeprecationWarning, ValueError):
            return None


def _floats(rows: list[str], width: int, key: str, text: str, path: Path) -> np.ndarray:
    """Parse statements with at least ``width`` numbers each into (R, W) float64 (W>=width)."""
    if not rows:
        return np.zeros((0, width))
    try:
        joined = " ".join(rows)
        flat = _fromstring(joined, np.float64)
        if flat is None:
            flat = np.array(joined.split(), dtype=np.float64)  # raises on the bad number
        counts = np.fromiter(map(len, map(str.split, rows)), np.int64, len(rows))
        if counts.min() >= width and (counts == counts[0]).all():
            return flat.reshape(len(rows), -1)
        if counts.min() < width:
            k = int(np.argmax(counts < width))
            raise MeshFormatError(f"{path}:{_line_of(text, key, k)}: '{key}' needs {width} "
                                  f"numbers, found {counts[k]}")
        common = int(counts.min())  # e.g. "v x y z" mixed with "v x y z r g b": keep xyz
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        cols = starts[:, None] + np.arange(common)
        return flat[cols]
    except ValueError:
        for k, row in enumerate(rows):
            try:
                [float(t) for t in row.split()]
            except ValueError:
                raise MeshFormatError(f"{path}:{_line_of(text, key, k)}: bad number in "
                                      f"'{key} {row.strip()}'") from None
        raise MeshFormatError(f"{path}: bad '{key}' data") from None


def _corners(rows: list[str], text: str, path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Face rows -> (C, 3) int64 raw (v, vt, vn) indices (0 = absent) and (Fp,) corner counts."""
    split = list(map(str.split, rows))
    counts = np.fromiter(map(len, split), np.int64, len(split))
    huge = _HUGE_INDEX.search(" ".join(rows))
    if huge:
        k = next(k for k, row in enumerate(rows) if _HUGE_INDEX.search(row))
        raise MeshFormatError(f"{path}:{_line_of(text, 'f', k)}: face index {huge.group()} is "
                              "out of range")
    if len(counts) and counts.min() < 3:
        k = int(np.argmax(counts < 3))
        raise MeshFormatError(f"{path}:{_line_of(text, 'f', k)}: face has {counts[k]} "
                              "vertices, needs at least 3")
    raw = _uniform_corners(rows, split, int(counts.sum()))
    if raw is not None:
        return raw, counts
    tokens = np.array([t for row in split for t in row]) if split else np.zeros(0, str)
    raw = np.zeros((len(tokens), 3), np.int64)
    slashes = np.char.count(tokens, "/") if len(tokens) else np.zeros(0, np.int64)
    if len(slashes) and slashes.max() > 2:
        raise MeshFormatError(f"{path}: face corner {str(tokens[np.argmax(slashes > 2)])!r} is not "
                              "v, v/vt, v//vn or v/vt/vn")
    for k in range(3):
        sel = slashes == k
        if not sel.any():
            continue
        joined = " ".join(tokens[sel].tolist()).replace("//", "/0/").replace("/", " ")
        try:
            vals = np.array(joined.split(), dtype=np.int64)
        except ValueError:
            bad = next((str(t) for t in tokens[sel] if not _CORNER.fullmatch(t)), "?")
            raise MeshFormatError(f"{path}: bad face corner {bad!r} (expected integer "
                                  "indices)") from None
        if len(vals) != sel.sum() * (k + 1):
            raise MeshFormatError(f"{path}: malformed face corners (empty index)")
        raw[sel, : k + 1] = vals.reshape(-1, k + 1)
    return raw, counts


def _uniform_corners(rows: list[str], split: list[list[str]], n: int) -> np.ndarray | None:
    """Fast path when every corner has the first one's form (v, v/vt, v//vn or v/vt/vn):
    (C, 3) raw indices, or None to take the general path."""
    if not n:
        return None
    first = split[0][0]
    slashes, double = first.count("/"), "//" in first
    joined = " ".join(rows)
    if slashes > 2 or joined.count("/") != n * slashes or joined.count("//") != (
            n if double else 0):
        return None
    vals = _fromstring(joined.replace("//", "/0/").replace("/", " "), np.int64)
    if vals is None or len(vals) != n * (slashes + 1) or "." in joined:
        return None
    raw = np.zeros((n, 3), np.int64)
    raw[:, :slashes + 1] = vals.reshape(n, slashes + 1)
    return raw


def _resolve(raw: np.ndarray, before: np.ndarray, total: int, what: str, path: Path,
             required: bool) -> np.ndarray:
    """1-based/negative OBJ indices -> 0-based, -1 where absent. ``before``: (C,) count of
    elements defined before each corner's face (for negative indices). A bad ``v`` index is an
    error; a bad ``vt``/``vn`` index is dropped (the corner has no UV/normal), with a warning."""
    out = np.where(raw > 0, raw - 1, np.where(raw < 0, before + raw, -1))
    if required and (raw == 0).any():
        raise MeshFormatError(f"{path}: a face uses {what} index 0 (OBJ indices start at 1)")
    bad = (raw != 0) & ((out < 0) | (out >= total))
    if bad.any():
        k = int(np.argmax(bad))
        if required:
            raise MeshFormatError(f"{path}: a face uses {what} index {raw[k]} but the file "
                                  f"defines {total} {what} entries")
        kind = "texture coordinates" if what == "vt" else "normals"
        log.warning("%s: %d of %d face corners use %s indices the file does not define (first "
                    "%d; it has %d %s entries); their %s are dropped, positions kept", path,
                    int(bad.sum()), len(raw), what, int(raw[k]), total, what, kind)
        out[bad] = -1
    return out


def _drop_repeats(vi: np.ndarray, counts: np.ndarray, path: Path) -> np.ndarray:
    """(C,) bool: corners to keep. A corner whose vertex equals the next corner's (cyclically,
    within its polygon) is dropped; so is every corner of a polygon left with under 3."""
    starts = np.cumsum(counts) - counts
    nxt = np.arange(1, len(vi) + 1)
    nxt[starts + counts - 1] = starts
    keep = vi != vi[nxt]
    if keep.all():
        return keep
    face = np.repeat(np.arange(len(counts)), counts)
    left = np.bincount(face[keep], minlength=len(counts))
    keep &= (left >= 3)[face]
    log.warning("%s: %d polygons repeat a vertex in a row; the repeats are dropped (%d polygons "
                "left with fewer than 3 vertices removed)", path,
                int((left < counts).sum()), int((left < 3).sum()))
    return keep


def _tuple_key(tuples: np.ndarray, nv: int, nvt: int, nvn: int) -> np.ndarray:
    """(C, 3) (v, vt, vn) with -1 = absent -> (C,) int64 keys equal iff the tuples are equal
    (rows viewed as bytes when the product of the ranges would overflow int64)."""
    if nv * (nvt + 1) * (nvn + 1) < 2**62:
        return (tuples[:, 0] * (nvt + 1) + tuples[:, 1] + 1) * (nvn + 1) + tuples[:, 2] + 1
    return np.ascontiguousarray(tuples).view(np.dtype((np.void, 24))).reshape(-1)


def _names_at(rest: np.ndarray, is_stmt: np.ndarray, last: np.ndarray) -> np.ndarray:
    """(Fp,) object array: the argument of the statement at index ``last`` ("" for -1)."""
    names = np.full(len(rest) + 1, "", dtype=object)
    names[np.flatnonzero(is_stmt)] = [str(r).strip() for r in rest[is_stmt]]
    return names[last]  # last == -1 picks the trailing ""


def parse_obj(data: bytes, path: Path) -> tuple[list[Primitive], list[str], list[str]]:
    """Parse OBJ bytes: primitives (material index = position in the returned name list),
    material names in order of first use (``""`` = no usemtl) and mtllib file names."""
    text = _decode(data, path)
    stmts = _STATEMENT.findall(text)
    if not stmts:
        return [], [], []
    keys_t = [st[0] for st in stmts]
    rest = np.array([st[1] for st in stmts], dtype=object)
    codes = {k: i for i, k in enumerate(dict.fromkeys(keys_t))}
    kc = np.array([codes[k] for k in keys_t], np.int32)
    if "fo" in codes:  # old spelling of "f"
        kc[kc == codes["fo"]] = codes.setdefault("f", len(codes))

    def is_(*names: str) -> np.ndarray:
        return np.isin(kc, [codes[n] for n in names if n in codes])

    known = {"v", "vt", "vn", "f", "usemtl", "g", "o", "mtllib", "s", "l", "p", "vp", "cstype",
             "deg", "curv", "surf", "parm", "end", "mg", "lod", "bevel", "c_interp", "d_interp",
             "shadow_obj", "trace_obj", "maplib", "usemap", "fo", "call", "csh", "ctech", "stech"}
    unknown = sorted(set(keys_t) - known)
    if unknown and not is_("v").any():
        raise MeshFormatError(f"{path}: not an OBJ file (unexpected statement "
                              f"{unknown[0]!r}, no vertices)")
    v = _floats(list(rest[is_("v")]), 3, "v", text, path)
    vt = _floats(list(rest[is_("vt")]), 1, "vt", text, path)
    vn = _floats(list(rest[is_("vn")]), 3, "vn", text, path)
    is_f = is_("f")
    mtllibs = [r.strip() for r in rest[is_("mtllib")]]
    if not is_f.any():
        prim = Primitive(positions=v[:, :3], triangles=np.zeros((0, 3), np.int64),
                         source_index=np.arange(len(v)))
        return ([prim] if len(v) else []), [], mtllibs
    raw, counts = _corners(list(rest[is_f]), text, path)
    # State at each face: how many v/vt/vn come before it, its material and group.
    stmt_idx = np.flatnonzero(is_f)
    n_before = {k: np.cumsum(is_(k))[stmt_idx] for k in ("v", "vt", "vn")}
    corner_face = np.repeat(np.arange(len(counts)), counts)
    vi = _resolve(raw[:, 0], n_before["v"][corner_face], len(v), "v", path, True)
    ti = _resolve(raw[:, 1], n_before["vt"][corner_face], len(vt), "vt", path, False)
    ni = _resolve(raw[:, 2], n_before["vn"][corner_face], len(vn), "vn", path, False)
    keep = _drop_repeats(vi, counts, path)
    if not keep.all():
        counts_kept = np.bincount(corner_face[keep], minlength=len(counts))
        stmt_idx, counts = stmt_idx[counts_kept > 0], counts_kept[counts_kept > 0]
        vi, ti, ni = vi[keep], ti[keep], ni[keep]
        corner_face = np.repeat(np.arange(len(counts)), counts)
        if not len(counts):
            raise MeshFormatError(f"{path}: every polygon repeats its vertices (no faces left)")
    pos = np.arange(len(kc))
    last_mtl = np.maximum.accumulate(np.where(is_("usemtl"), pos, -1))[stmt_idx]
    last_grp = np.maximum.accumulate(np.where(is_("g", "o"), pos, -1))[stmt_idx]
    mtl_name = _names_at(rest, is_("usemtl"), last_mtl)
    group_name = _names_at(rest, is_("g", "o"), last_grp)
    materials = list(dict.fromkeys(mtl_name.tolist()))
    lookup = {m: i for i, m in enumerate(materials)}
    face_mtl = np.fromiter((lookup[m] for m in mtl_name), np.int64, len(mtl_name))
    # Fan triangulation over all faces at once, in corner-index space.
    face_start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    ntri = counts - 2
    tri_face = np.repeat(np.arange(len(counts)), ntri)
    fan = np.arange(int(ntri.sum())) - np.repeat(np.cumsum(ntri) - ntri, ntri) + 1
    tri_corners = face_start[tri_face][:, None] + np.stack([np.zeros_like(fan), fan, fan + 1], 1)
    colors = v[:, 3:6] if v.shape[1] >= 6 else None
    prims: list[Primitive] = []
    for m in range(len(materials)):
        tsel = face_mtl[tri_face] == m
        csel = face_mtl[corner_face] == m
        corner_ids = np.flatnonzero(csel)
        tuples = np.stack([vi[csel], ti[csel], ni[csel]], axis=1)
        _, first, inverse = np.unique(_tuple_key(tuples, len(v), len(vt), len(vn)),
                                      return_index=True, return_inverse=True)
        order = np.argsort(first, kind="stable")
        rank = np.empty_like(order)
        rank[order] = np.arange(len(order))
        vert_of_corner = np.full(len(vi), -1, np.int64)
        vert_of_corner[corner_ids] = rank[inverse.reshape(-1)]
        verts = tuples[first[order]]
        prim = Primitive(positions=v[verts[:, 0], :3].copy(),
                         triangles=vert_of_corner[tri_corners[tsel]],
                         source_index=verts[:, 0].copy(), material=m)
        has_uv = verts[:, 1] >= 0
        if has_uv.any():
            tex = vt[np.maximum(verts[:, 1], 0)]
            tex_v = tex[:, 1] if tex.shape[1] >= 2 else np.zeros(len(tex))
            prim.uv = np.where(has_uv[:, None], np.c_[tex[:, 0], 1.0 - tex_v], 0.0)
        if (verts[:, 2] >= 0).any():
            prim.normals = np.where(verts[:, 2:3] >= 0, vn[np.maximum(verts[:, 2], 0)], 0.0)
        if colors is not None:
            prim.colors = np.c_[colors[verts[:, 0]], np.ones(len(verts))]
        groups = [g for g in dict.fromkeys(group_name[face_mtl == m].tolist()) if g]
        prim.name = materials[m] or (groups[0] if groups else path.stem)
        prims.append(prim)
    return prims, materials, mtllibs


def parse_mtl(data: bytes, path: Path, max_bytes: int) -> dict[str, Material]:
    """Parse an MTL file: ``newmtl``, ``Kd``, ``d``/``Tr`` and ``map_Kd`` (texture read)."""
    text = _decode(data, path)
    out: dict[str, Material] = {}
    cur: Material | None = None
    for line in text.splitlines():  # a handful of lines per material, not per vertex
        parts = line.split("#", 1)[0].split(None, 1)
        if not parts:
            continue
        key, val = parts[0], (parts[1].strip() if len(parts) > 1 else "")
        if key == "newmtl":
            cur = out[val] = Material(name=val)
        elif cur is None:
            continue
        elif key == "Kd":
            try:
                rgb = [float(x) for x in val.split()[:3]]
            except ValueError:
                raise MeshFormatError(f"{path}: bad Kd {val!r} in material {cur.name!r}") from None
            if len(rgb) == 3:
                cur.base_color = (*rgb, cur.base_color[3])
        elif key in ("d", "Tr"):
            try:
                a = float(val.split()[-1])
            except (ValueError, IndexError):
                raise MeshFormatError(f"{path}: bad {key} {val!r} in material "
                                      f"{cur.name!r}") from None
            cur.base_color = (*cur.base_color[:3], a if key == "d" else 1.0 - a)
        elif key == "map_Kd" and val:
            name = val if not val.startswith("-") else val.split()[-1]
            _load_texture(cur, name, path, max_bytes)
    return out


def _load_texture(mat: Material, name: str, mtl_path: Path, max_bytes: int) -> None:
    target = resolve_inside(mtl_path.parent, name, mtl_path, "texture path")
    if not target.is_file():
        log.warning("%s: texture %s of material %r not found; using its color only",
                    mtl_path, name, mat.name)
        return
    data = read_file_limited(target, max_bytes, "texture")
    mat.texture, mat.texture_mime = encode_texture(data, target)
    mat.texture_name = target.name


def encode_texture(data: bytes, path: Path) -> tuple[bytes, str]:
    """Texture bytes as glTF accepts them: PNG/JPEG kept as is, anything else -> PNG."""
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return data, "image/png"
    if data[:3] == b"\xff\xd8\xff":
        return data, "image/jpeg"
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(_io.BytesIO(data)) as img:
            buf = _io.BytesIO()
            img.save(buf, format="PNG")
    except (UnidentifiedImageError, OSError) as exc:
        raise InputError(f"{path}: texture is not a readable image ({exc})") from None
    return buf.getvalue(), "image/png"


def load_obj(path: Path, max_bytes: int) -> Asset:
    """Read an OBJ and its materials (see the module docstring for conventions)."""
    data = read_file_limited(path, max_bytes)
    prims, names, mtllibs = parse_obj(data, path)
    library: dict[str, Material] = {}
    for lib in mtllibs:
        target = resolve_inside(path.parent, lib, path, "mtllib")
        if not target.is_file():
            log.warning("%s: material library %s not found; using default materials", path, lib)
            continue
        library.update(parse_mtl(read_file_limited(target, max_bytes, "mtl file"), target,
                                 max_bytes))
    materials = [library.get(n) or Material(name=n or "default") for n in names]
    return Asset(path=path, format="obj", primitives=prims, materials=materials)
