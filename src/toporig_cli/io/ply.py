"""PLY reader (ascii, binary little- and big-endian), numpy throughout.

Conventions:
- One :class:`Primitive`, vertices in file order (``source_index`` = file index).
- ``face`` lists (``vertex_indices``/``vertex_index``) are fan-triangulated (v0, vi, vi+1).
- ``tristrips`` lists (strips separated by -1) become triangles as glTF does it, triangle i of
  a strip being (v_i, v_{i+1+i%2}, v_{i+2-i%2}); the degenerate ones that stitch strips
  together are dropped (one warning line). They follow the ``face`` triangles.
- Vertex colors ``red/green/blue[/alpha]`` (uchar -> /255, float kept) become ``colors``.
- UVs from ``s,t`` / ``u,v`` / ``texture_u,texture_v`` / ``texture_s,texture_t``; v is
  flipped to the glTF convention (``1 - v``), as for OBJ.
- A binary body longer than its header declares is refused (header and body disagree).
- Binary faces of mixed polygon sizes are walked face by face (uniform sizes, the usual case,
  are read in one numpy call).
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from toporig_cli.core.asset import Asset, Primitive
from toporig_cli.errors import MeshFormatError
from toporig_cli.io import read_file_limited

log = logging.getLogger(__name__)

_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2",
          "int16": "i2", "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4",
          "uint": "u4", "uint32": "u4", "float": "f4", "float32": "f4", "double": "f8",
          "float64": "f8"}
_UV_NAMES = (("s", "t"), ("u", "v"), ("texture_u", "texture_v"), ("texture_s", "texture_t"))


@dataclass
class _Prop:
    name: str
    dtype: str  # numpy type code without byte order
    count_dtype: str | None = None  # set for list properties


@dataclass
class _Element:
    name: str
    count: int
    props: list[_Prop] = field(default_factory=list)


def _parse_header(data: bytes, path: Path) -> tuple[str, list[_Element], int]:
    if not data.startswith(b"ply"):
        raise MeshFormatError(f"{path}: not a PLY file (missing 'ply' magic)")
    m = re.search(rb"end_header[ \t]*\r?\n", data[:1 << 20])
    if not m:
        raise MeshFormatError(f"{path}: PLY header has no 'end_header' (truncated or corrupt)")
    fmt = None
    elements: list[_Element] = []
    for lineno, raw in enumerate(data[:m.start()].decode("ascii", "replace").splitlines(), 1):
        parts = raw.split()
        if not parts or parts[0] in ("ply", "comment", "obj_info"):
            continue
        where = f"{path}:{lineno}"
        if parts[0] == "format":
            if len(parts) < 2 or parts[1] not in ("ascii", "binary_little_endian",
                                                   "binary_big_endian"):
                raise MeshFormatError(f"{where}: unknown PLY format {' '.join(parts[1:])!r}")
            fmt = parts[1]
        elif parts[0] == "element":
            try:
                elements.append(_Element(parts[1], int(parts[2])))
            except (IndexError, ValueError):
                raise MeshFormatError(f"{where}: bad element line {raw.strip()!r}") from None
            if elements[-1].count < 0:
                raise MeshFormatError(f"{where}: negative element count")
        elif parts[0] == "property":
            if not elements:
                raise MeshFormatError(f"{where}: property before any element")
            try:
                if parts[1] == "list":
                    prop = _Prop(parts[4], _TYPES[parts[3]], _TYPES[parts[2]])
                    if prop.count_dtype[0] not in "iu":
                        raise MeshFormatError(f"{where}: list count type {parts[2]!r} is not "
                                              "an integer type")
                else:
                    prop = _Prop(parts[2], _TYPES[parts[1]])
            except (IndexError, KeyError):
                raise MeshFormatError(f"{where}: bad property line {raw.strip()!r}") from None
            elements[-1].props.append(prop)
        else:
            raise MeshFormatError(f"{where}: unexpected header line {raw.strip()!r}")
    if fmt is None:
        raise MeshFormatError(f"{path}: PLY header has no 'format' line")
    return fmt, elements, m.end()


def _read_binary(data: bytes, offset: int, el: _Element, order: str,
                 path: Path) -> tuple[dict[str, np.ndarray | list[np.ndarray]], int]:
    """Read one binary element -> ({prop: (count,) array or (count, L) list array}, offset)."""
    short = f"{path}: truncated PLY (element {el.name!r} runs past the end of the file)"
    if all(p.count_dtype is None for p in el.props):
        dt = np.dtype([(p.name, order + p.dtype) for p in el.props])
        end = offset + dt.itemsize * el.count
        if end > len(data):
            raise MeshFormatError(short)
        rec = np.frombuffer(data, dt, el.count, offset)
        return {p.name: rec[p.name] for p in el.props}, end
    lists = [p for p in el.props if p.count_dtype is not None]
    if len(lists) == 1 and el.props[0] is lists[0] and el.count:
        # The usual face layout: one leading list. Try "every list has the first one's size".
        p = lists[0]
        cdt = np.dtype(order + p.count_dtype)
        if offset + cdt.itemsize > len(data):
            raise MeshFormatError(short)
        n = int(np.frombuffer(data, cdt, 1, offset)[0])
        if n < 0:
            raise MeshFormatError(f"{path}: element {el.name!r} has a list of {n} items")
        rest = [(q.name, order + q.dtype) for q in el.props[1:]]
        dt = np.dtype([("n", cdt), ("items", order + p.dtype, (n,))] + rest)
        end = offset + dt.itemsize * el.count
        if end <= len(data):
            rec = np.frombuffer(data, dt, el.count, offset)
            if (rec["n"] == n).all():
                out: dict = {p.name: rec["items"].reshape(el.count, n)}
                out.update({q.name: rec[q.name] for q in el.props[1:]})
                return out, end
    # Mixed list sizes: walk the records (one struct call per record and property).
    cols: dict[str, list] = {p.name: [] for p in el.props}
    for _ in range(el.count):
        for p in el.props:
            if p.count_dtype is None:
                dt1 = np.dtype(order + p.dtype)
                if offset + dt1.itemsize > len(data):
                    raise MeshFormatError(short)
                cols[p.name].append(np.frombuffer(data, dt1, 1, offset)[0])
                offset += dt1.itemsize
            else:
                cdt = np.dtype(order + p.count_dtype)
                idt = np.dtype(order + p.dtype)
                if offset + cdt.itemsize > len(data):
                    raise MeshFormatError(short)
                n = int(np.frombuffer(data, cdt, 1, offset)[0])
                if n < 0:
                    raise MeshFormatError(f"{path}: element {el.name!r} has a list of {n} "
                                          "items")
                offset += cdt.itemsize
                if offset + n * idt.itemsize > len(data):
                    raise MeshFormatError(short)
                cols[p.name].append(np.frombuffer(data, idt, n, offset))
                offset += n * idt.itemsize
    return {p.name: (cols[p.name] if p.count_dtype else np.array(cols[p.name]))
            for p in el.props}, offset


def _cast(values: np.ndarray, dtype: str, path: Path, el: _Element, name: str) -> np.ndarray:
    """Parsed ascii numbers -> the declared type; integers must be integral and in range."""
    dt = np.dtype(dtype)
    if dt.kind in "iu":
        info = np.iinfo(dt)
        if not (np.isfinite(values).all() and (values == np.round(values)).all()
                and values.min(initial=0) >= info.min and values.max(initial=0) <= info.max):
            raise MeshFormatError(f"{path}: element {el.name!r} property {name!r} holds values "
                                  f"that are not {dt.name} integers")
    elif dt == np.float32:
        with np.errstate(over="ignore"):
            return values.astype(dt)  # out-of-range floats become inf, caught by the checks
    return values.astype(dt)


def _read_ascii(lines: list[str], start: int, el: _Element,
                path: Path) -> tuple[dict[str, np.ndarray | list[np.ndarray]], int]:
    rows = lines[start:start + el.count]
    if len(rows) < el.count:
        raise MeshFormatError(f"{path}: truncated PLY (element {el.name!r} has {len(rows)} of "
                              f"{el.count} rows)")
    if not el.count:
        return {p.name: np.zeros(0) for p in el.props}, start
    split = list(map(str.split, rows))
    counts = np.fromiter(map(len, split), np.int64, len(split))
    try:
        flat = np.array([t for r in split for t in r], dtype=np.float64)
    except ValueError:
        raise MeshFormatError(f"{path}: bad number in element {el.name!r}") from None
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    out: dict = {}
    col = np.zeros(el.count, np.int64)  # position of the next token in each row
    for p in el.props:
        if np.any(col >= counts):
            raise MeshFormatError(f"{path}: element {el.name!r} row too short for {p.name!r}")
        if p.count_dtype is None:
            out[p.name] = _cast(flat[starts + col], p.dtype, path, el, p.name)  # as declared
            col += 1
        else:
            n = _cast(flat[starts + col], p.count_dtype, path, el, p.name).astype(np.int64)
            col += 1
            if (n < 0).any():
                raise MeshFormatError(f"{path}: element {el.name!r} has a list of negative "
                                      "length")
            if (col + n > counts).any():
                raise MeshFormatError(f"{path}: element {el.name!r} list {p.name!r} is longer "
                                      "than its row")
            if (n == n[0]).all():
                out[p.name] = _cast(flat[(starts + col)[:, None] + np.arange(n[0])], p.dtype,
                                    path, el, p.name)
            else:  # mixed polygon sizes: one slice per row
                first = np.repeat(starts + col, n)
                idx = first + np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
                items = _cast(flat[idx], p.dtype, path, el, p.name)
                out[p.name] = np.split(items, np.cumsum(n)[:-1])
            col += n
    return out, start + el.count


def _fan(lists: np.ndarray | list[np.ndarray]) -> np.ndarray:
    """Polygon index lists -> (F, 3) int64 fan triangles (v0, vi, vi+1), in order."""
    if isinstance(lists, np.ndarray) and lists.ndim == 2:
        n = lists.shape[1]
        if n < 3:
            return np.zeros((0, 3), np.int64)
        i = np.arange(1, n - 1)
        tri = np.stack([np.repeat(lists[:, :1], n - 2, 1), lists[:, i], lists[:, i + 1]], -1)
        return tri.reshape(-1, 3).astype(np.int64)
    counts = np.fromiter(map(len, lists), np.int64, len(lists))
    flat = np.concatenate(lists).astype(np.int64) if len(lists) else np.zeros(0, np.int64)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    ntri = np.maximum(counts - 2, 0)
    face = np.repeat(np.arange(len(counts)), ntri)
    fan = np.arange(int(ntri.sum())) - np.repeat(np.cumsum(ntri) - ntri, ntri) + 1
    s = start[face]
    return np.stack([flat[s], flat[s + fan], flat[s + fan + 1]], 1)


def _strip_triangles(strips: dict, path: Path) -> np.ndarray:
    """A ``tristrips`` element -> (F, 3) int64 triangles, stitching degenerates dropped."""
    key = next((k for k in ("vertex_indices", "vertex_index") if k in strips), None)
    if key is None:
        raise MeshFormatError(f"{path}: PLY tristrips element has no vertex_indices list")
    lists = strips[key]
    if isinstance(lists, np.ndarray):  # rows of one length
        flat = np.c_[lists.reshape(len(lists), -1).astype(np.int64),
                     np.full(len(lists), -1)].reshape(-1)
    else:
        flat = np.concatenate([np.append(np.asarray(r, np.int64), -1) for r in lists] or
                              [np.zeros(0, np.int64)])
    if not len(flat):
        return np.zeros((0, 3), np.int64)
    ends = np.flatnonzero(flat < 0)  # -1 ends a strip, and so does the end of each row
    start = np.r_[0, ends[:-1] + 1][np.searchsorted(ends, np.arange(len(flat)))]
    i = np.arange(len(flat) - 2)
    in_strip = (flat[i] >= 0) & (flat[i + 1] >= 0) & (flat[i + 2] >= 0)
    i = i[in_strip]
    odd = (i - start[i]) % 2
    tri = np.stack([flat[i], flat[i + 1 + odd], flat[i + 2 - odd]], 1)
    degenerate = (tri[:, 0] == tri[:, 1]) | (tri[:, 1] == tri[:, 2]) | (tri[:, 0] == tri[:, 2])
    if degenerate.any():
        log.warning("%s: PLY tristrips give %d triangles; %d degenerate ones (strip stitching) "
                    "are dropped", path, len(tri), int(degenerate.sum()))
    return tri[~degenerate]


def parse_ply(data: bytes, path: Path) -> Primitive:
    """PLY bytes -> one Primitive (see the module docstring)."""
    fmt, elements, offset = _parse_header(data, path)
    values: dict[str, dict] = {}
    if fmt == "ascii":
        lines = [ln for ln in data[offset:].decode("ascii", "replace").splitlines() if ln.strip()]
        pos = 0
        for el in elements:
            values[el.name], pos = _read_ascii(lines, pos, el, path)
    else:
        order = "<" if fmt == "binary_little_endian" else ">"
        for el in elements:
            values[el.name], offset = _read_binary(data, offset, el, order, path)
        if data[offset:].strip(b"\0 \t\r\n"):
            raise MeshFormatError(f"{path}: PLY body has {len(data) - offset} bytes more than "
                                  "its header declares (the header and body disagree)")
    if "vertex" not in values:
        raise MeshFormatError(f"{path}: PLY has no 'vertex' element")
    vert = values["vertex"]
    if not all(k in vert for k in "xyz"):
        raise MeshFormatError(f"{path}: PLY vertex element lacks x/y/z")
    positions = np.stack([np.asarray(vert[k], np.float64) for k in "xyz"], 1)
    triangles = np.zeros((0, 3), np.int64)
    face = values.get("face", {})
    key = next((k for k in ("vertex_indices", "vertex_index") if k in face), None)
    if face and key is None:
        raise MeshFormatError(f"{path}: PLY face element has no vertex_indices list")
    if key is not None and len(face[key]):
        lists = face[key]
        short = [len(r) < 3 for r in lists] if isinstance(lists, list) else \
            ([True] * len(lists) if lists.shape[1] < 3 else [])
        if any(short):
            raise MeshFormatError(f"{path}: PLY face {short.index(True)} has fewer than 3 "
                                  "vertices")
        triangles = _fan(lists)
    if "tristrips" in values:
        triangles = np.concatenate([triangles, _strip_triangles(values["tristrips"], path)])
    prim = Primitive(positions=positions, triangles=triangles, name=path.stem,
                     source_index=np.arange(len(positions)))
    for un, vn in _UV_NAMES:
        if un in vert and vn in vert:
            prim.uv = np.c_[np.asarray(vert[un], np.float64), 1.0 - np.asarray(vert[vn],
                                                                               np.float64)]
            break
    if all(k in vert for k in ("nx", "ny", "nz")):
        prim.normals = np.stack([np.asarray(vert[k], np.float64) for k in ("nx", "ny", "nz")], 1)
    if all(k in vert for k in ("red", "green", "blue")):
        chans = [vert[k] for k in ("red", "green", "blue", "alpha") if k in vert]
        col = np.stack([np.asarray(c, np.float64) for c in chans], 1)
        vprops = {p.name: p for p in next(e for e in elements if e.name == "vertex").props}
        if vprops["red"].dtype[0] in "iu":
            col = col / 255.0
        prim.colors = np.c_[col, np.ones(len(col))] if col.shape[1] == 3 else col
    return prim


def load_ply(path: Path, max_bytes: int) -> Asset:
    """Read a PLY file into a one-primitive Asset."""
    prim = parse_ply(read_file_limited(path, max_bytes), path)
    return Asset(path=path, format="ply", primitives=[prim])
