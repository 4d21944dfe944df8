"""Seeded mutants of the example heads for the bad-input fuzz (tests/test_fuzz.py runs a
subset in CI, benchmarks/fuzz.py the full set).

A mutant is one or more files (the mesh plus, for glTF, its resources) made from a seed
(``examples/head.glb``, ``cartoon.glb``, ``head.obj``, ``head.ply``) by one mutation of one
class. ``mutants(seeds, n, seed)`` yields them deterministically: the same arguments give the
same bytes. Classes: byte flips, truncation, GLB header/chunk lies, accessor lies (count,
offset, stride, componentType, normalized, min/max), sparse lies, node transform lies, deep
nesting, huge numbers, non-finite values, random JSON values, bad image URIs, OBJ index
overflow / huge coordinates / tolerated quirks, PLY header/body mismatches.
"""

from __future__ import annotations

import base64
import json
import random
import re
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
SEEDS = ("head.glb", "cartoon.glb", "head.obj", "head.ply")
DEEP = "\x00deep\x00"  # placeholder for a nesting too deep for json.dumps


@dataclass
class Mutant:
    """Files of one mutant: ``files[main]`` is the mesh handed to ``toporig rig``."""

    name: str
    klass: str
    seed: str
    main: str
    files: dict[str, bytes] = field(default_factory=dict)


def read_glb(data: bytes) -> tuple[dict, bytes]:
    """A well-formed GLB -> (JSON document, BIN chunk)."""
    jlen = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20:20 + jlen])
    blen = struct.unpack_from("<I", data, 20 + jlen)[0]
    return doc, data[28 + jlen:28 + jlen + blen]


def write_glb(doc: dict, blob: bytes) -> bytes:
    """(document, BIN) -> GLB bytes, lengths and padding as the spec says. NaN/inf are written
    as Python's json does (NaN, Infinity): that is the point of some mutants."""
    deep = doc.pop("_deep", None)
    js = json.dumps(doc, separators=(",", ":")).encode()
    if deep is not None:
        js = js.replace(json.dumps(DEEP).encode(), deep.encode())
    js += b" " * (-len(js) % 4)
    blob += b"\0" * (-len(blob) % 4)
    total = 12 + 8 + len(js) + 8 + len(blob)
    return (struct.pack("<4sII", b"glTF", 2, total) + struct.pack("<II", len(js), 0x4E4F534A)
            + js + struct.pack("<II", len(blob), 0x004E4942) + blob)


def _png() -> bytes:
    raw = b"\0\xff\x80\x40"  # the one row of a 1x1 RGB image: filter byte + pixel
    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(
            ">I", zlib.crc32(kind + body) & 0xFFFFFFFF)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", 1, 1, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))


# --- byte-level mutations (every format) ---------------------------------------------------

def byte_flip(rng: random.Random, data: bytes) -> tuple[str, bytes]:
    out = bytearray(data)
    k = rng.randint(1, 8)
    for _ in range(k):
        out[rng.randrange(len(out))] = rng.randrange(256)
    return f"flip{k}", bytes(out)


def truncate(rng: random.Random, data: bytes) -> tuple[str, bytes]:
    cut = rng.choice([rng.randrange(len(data)), rng.randrange(64), len(data) - rng.randint(1, 64)])
    return f"cut{cut}", data[:max(cut, 0)]


# --- GLB / glTF ------------------------------------------------------------------------------

def chunk_lie(rng: random.Random, data: bytes) -> tuple[str, bytes]:
    out = bytearray(data)
    jlen = struct.unpack_from("<I", data, 12)[0]
    field_at, name = rng.choice([(8, "total"), (12, "jsonlen"), (16, "jsontype"),
                                 (20 + jlen, "binlen"), (24 + jlen, "bintype"), (4, "version")])
    old = struct.unpack_from("<I", out, field_at)[0]
    new = rng.choice([0, 1, old - 4, old + 4, old * 2, 2**32 - 1, old // 2])
    struct.pack_into("<I", out, field_at, max(0, min(new, 2**32 - 1)))
    return f"{name}={new}", bytes(out)


def _json_edit(doc: dict, blob: bytes, rng: random.Random) -> tuple[str, str]:
    """Apply one JSON lie in place; (class, name)."""
    accs, views, nodes = doc["accessors"], doc["bufferViews"], doc["nodes"]
    kind = rng.choice(["accessor", "view", "sparse", "node", "nesting", "huge", "nonfinite",
                       "random"])
    if kind == "accessor":
        i = rng.randrange(len(accs))
        key, val = rng.choice([
            ("count", rng.choice([0, -1, accs[i]["count"] + 1, accs[i]["count"] * 2, 2**32,
                                  "10", 1.5])),
            ("byteOffset", rng.choice([1, 2, 3, 4, -4, 2**40, "0"])),
            ("componentType", rng.choice([5120, 5121, 5122, 5123, 5125, 5126, 5124, 0, "5126",
                                          5126.0, None])),
            ("type", rng.choice(["VEC2", "VEC3", "VEC4", "SCALAR", "MAT4", "vec3", 3])),
            ("normalized", rng.choice([True, False, "yes", 1])),
            ("min", rng.choice([[float("inf")] * 3, [0, 0, 0], [-1e9] * 3, [1, 2], "x"])),
            ("max", rng.choice([[float("inf")] * 3, [0, 0, 0], [1e9] * 3, [float("nan")] * 3]))])
        accs[i][key] = val
        return "accessor lie", f"accessors[{i}].{key}={val!r}"
    if kind == "view":
        i = rng.randrange(len(views))
        key, val = rng.choice([("byteStride", rng.choice([1, 3, 6, 8, 12, 16, 256, 2**31])),
                               ("byteLength", rng.choice([0, 1, views[i]["byteLength"] * 2,
                                                          views[i]["byteLength"] - 1])),
                               ("byteOffset", rng.choice([1, 2**33, len(blob)])),
                               ("buffer", rng.choice([1, -1, "0"]))])
        views[i][key] = val
        return "accessor lie", f"bufferViews[{i}].{key}={val!r}"
    if kind == "sparse":
        i = doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]
        n = rng.choice([1, 2, 3, accs[i]["count"] + 1, 0])
        itype = rng.choice([5121, 5123, 5125, 5126])
        off = len(blob)
        blob_extra = struct.pack(f"<{max(n, 1)}I", *([rng.choice([0, 5, 2**31])] * max(n, 1)))
        views.append({"buffer": 0, "byteOffset": off, "byteLength": len(blob_extra)})
        accs[i]["sparse"] = {"count": n, "indices": {"bufferView": len(views) - 1,
                                                     "componentType": itype},
                             "values": {"bufferView": rng.choice([len(views) - 1, 99])}}
        doc["_blob_extra"] = base64.b64encode(blob_extra).decode()
        return "sparse lie", f"sparse n={n} itype={itype}"
    if kind == "node":
        node = nodes[0]
        key, val = rng.choice([
            ("rotation", rng.choice([[0, 0, 0, 0], [float("nan"), 0, 0, 1], [0, 0, 0, 2],
                                     [0, 0, 0.7071, 0.7071]])),
            ("scale", rng.choice([[float("inf")] * 3, [1e308] * 3, [0, 0, 0], [1, 1, -1],
                                  [1e-300] * 3, [100, 100, 100]])),
            ("translation", rng.choice([[float("nan"), 0, 0], [1e308, 0, 0], [1e39, 0, 0],
                                        [5, 0, 0]])),
            ("matrix", rng.choice([[0.0] * 16, [float("nan")] * 16,
                                   [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1],
                                   [1, 0, 0, 1, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1], [1] * 15])),
            ("children", rng.choice([[0], [5], "x"]))])
        node[key] = val
        return "node transform lie", f"nodes[0].{key}={val!r}"[:80]
    if kind == "nesting":
        depth = rng.choice([20, 60, 100, 1500, 5000])
        opener = rng.choice(['[', '{"a":'])
        closer = "]" if opener == "[" else "}"
        doc.setdefault("extras", {})["deep"] = DEEP  # spliced in by write_glb: json recurses
        doc["_deep"] = opener * depth + "1" + closer * depth
        return "deep nesting", f"depth {depth}"
    if kind == "huge":
        target = rng.choice([(accs, "count"), (views, "byteLength"), (views, "byteOffset"),
                             (nodes, "mesh"), (doc["meshes"][0]["primitives"], "indices"),
                             (doc["meshes"][0]["primitives"], "material")])
        val = rng.choice([2**63, 2**64, 10**30, 1e308, -2**63])
        target[0][rng.randrange(len(target[0]))][target[1]] = val
        return "huge numbers", f"{target[1]}={val:.3g}"
    if kind == "nonfinite":
        val = rng.choice([float("nan"), float("inf"), float("-inf")])
        spot = rng.choice(["min", "max", "baseColorFactor", "metallicFactor", "weights"])
        if spot in ("min", "max"):
            accs[0][spot] = [val, 0, 0]
        elif spot == "weights":
            doc["meshes"][0]["weights"] = [val]
        else:
            doc["materials"][0].setdefault("pbrMetallicRoughness", {})[spot] = (
                [val, 1, 1, 1] if spot == "baseColorFactor" else val)
        return "non-finite values", f"{spot}={val}"
    paths = list(json_paths(doc, items=8))
    where = rng.choice(paths)
    val = rng.choice([-1, 10**9, "x", None, [], {}, 1.5, True, [1, 2], {"a": 1}, 0])
    node_ = doc
    for key in where[:-1]:
        node_ = node_[key]
    node_[where[-1]] = val
    return "random JSON value", f"{'/'.join(map(str, where))}={val!r}"[:80]


def json_paths(obj, prefix: tuple = (), items: int | None = None) -> Iterator[tuple]:
    """Every key path into a JSON value (the first ``items`` of each list, if given)."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield prefix + (k,)
            yield from json_paths(v, prefix + (k,), items)
    elif isinstance(obj, list):
        for i, v in enumerate(obj[:items]):
            yield prefix + (i,)
            yield from json_paths(v, prefix + (i,), items)


def json_lie(rng: random.Random, data: bytes) -> tuple[str, str, bytes]:
    doc, blob = read_glb(data)
    klass, name = _json_edit(doc, blob, rng)
    extra = doc.pop("_blob_extra", None)
    if extra:
        blob = blob + base64.b64decode(extra)
        doc["buffers"][0]["byteLength"] = len(blob)
    return klass, name, write_glb(doc, blob)


def image_uri(rng: random.Random, data: bytes) -> tuple[str, dict[str, bytes], str]:
    """A textured copy whose image uri lies. Returns (name, extra files, uri)."""
    uri = rng.choice([".", "", "..", "../outside.png", "/etc/passwd", "http://example.com/a.png",
                      "missing.png", "data:image/png;base64,###", "sub/", "a b.png", "tex.png",
                      "data:image/png;base64," + base64.b64encode(_png()).decode(),
                      "%2e%2e/outside.png", "tex.png?x=1"])
    return f"uri={uri[:40]!r}", ({"tex.png": _png()} if "tex" in uri else {}), uri


def textured(data: bytes, uri: str) -> bytes:
    doc, blob = read_glb(data)
    doc["images"] = [{"uri": uri, "mimeType": "image/png"}]
    doc["textures"] = [{"source": 0}]
    doc["materials"][0].setdefault("pbrMetallicRoughness", {})["baseColorTexture"] = {"index": 0}
    return write_glb(doc, blob)


# --- OBJ -------------------------------------------------------------------------------------

def obj_lie(rng: random.Random, data: bytes) -> tuple[str, str, bytes]:
    text = data.decode("utf-8", "replace")
    lines = text.split("\n")
    faces = [i for i, ln in enumerate(lines) if ln.startswith("f ")]
    verts = [i for i, ln in enumerate(lines) if ln.startswith("v ")]
    kind = rng.choice(["index", "index", "coord", "dangling", "tolerated", "text"])
    if kind == "index":
        i = rng.choice(faces)
        val = rng.choice(["9223372036854775808", "18446744073709551616", str(10**30), "0",
                          "-99999999", str(len(verts) + 1), "1e3", "2.5", "-0"])
        parts = lines[i].split()
        k = rng.randrange(1, len(parts))
        corner = parts[k].split("/")
        corner[rng.randrange(len(corner))] = val
        parts[k] = "/".join(corner)
        lines[i] = " ".join(parts)
        return "OBJ index overflow", f"line {i + 1} index {val}", "\n".join(lines).encode()
    if kind == "coord":
        i = rng.choice(verts)
        val = rng.choice(["1e39", "1e308", "-1e39", "nan", "inf", "1e-320", "3.4e38", "0x10"])
        parts = lines[i].split()
        parts[rng.randrange(1, 4)] = val
        lines[i] = " ".join(parts)
        return "huge numbers", f"line {i + 1} coordinate {val}", "\n".join(lines).encode()
    if kind == "dangling":
        which = rng.choice(["vt", "vn"])
        for i in rng.sample(faces, min(len(faces), rng.choice([1, 50, len(faces)]))):
            parts = lines[i].split()
            parts[1:] = [(c.split("/")[0] + "/" + c.split("/")[1] + "/99999999" if which == "vn"
                          else c.split("/")[0] + "/99999999") if "/" in c else c
                         for c in parts[1:]]
            lines[i] = " ".join(parts)
        return "OBJ tolerated", f"dangling {which}", "\n".join(lines).encode()
    if kind == "tolerated":
        how = rng.choice(["negative", "continuation", "repeat"])
        for i in rng.sample(faces, 40):
            parts = lines[i].split()
            if how == "negative":
                parts[1:] = [str(int(c.split("/")[0]) - 1 - len(verts)) for c in parts[1:]]
            elif how == "continuation":
                parts.insert(2, "\\\n ")
            else:
                parts.insert(2, parts[1])
            lines[i] = " ".join(parts)
        return "OBJ tolerated", how, "\n".join(lines).encode()
    how = rng.choice(["drop faces", "only faces", "dup line", "binary", "bad keyword"])
    if how == "drop faces":
        lines = [ln for ln in lines if not ln.startswith("f ")]
    elif how == "only faces":
        lines = [ln for ln in lines if not ln.startswith("v")]
    elif how == "dup line":
        i = rng.randrange(len(lines))
        lines.insert(i, lines[i] + " " + lines[i])
    elif how == "binary":
        lines.insert(1, "\0\1\2")
    else:
        lines.insert(rng.randrange(len(lines)), "fx 1 2 3")
    return "OBJ/PLY text lie", how, "\n".join(lines).encode()


# --- PLY -------------------------------------------------------------------------------------

def ply_lie(rng: random.Random, data: bytes) -> tuple[str, str, bytes]:
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header, body = data[:end].decode(), data[end:]
    how = rng.choice(["endian", "vertex count", "face count", "type", "list type", "tristrips",
                      "no end_header", "ascii body", "drop property"])
    if how == "endian":
        header = header.replace("binary_little_endian", "binary_big_endian")
    elif how == "vertex count":
        header = re.sub(r"element vertex (\d+)", lambda m: f"element vertex "
                        f"{rng.choice([0, int(m.group(1)) + 1, int(m.group(1)) * 2, 2**40])}",
                        header)
    elif how == "face count":
        header = re.sub(r"element face (\d+)", lambda m: f"element face "
                        f"{rng.choice([0, int(m.group(1)) - 1, int(m.group(1)) + 5])}", header)
    elif how == "type":
        kind = rng.choice(["double", "int", "uchar", "quad"])
        header = header.replace("property float x", f"property {kind} x")
    elif how == "list type":
        header = re.sub(r"property list \w+ \w+", f"property list "
                        f"{rng.choice(['uint', 'float', 'short'])} int", header)
    elif how == "tristrips":
        header = header.replace("element face", "element tristrips")
    elif how == "no end_header":
        header = header.replace("end_header", "end_hdr")
    elif how == "ascii body":
        header = header.replace("binary_little_endian", "ascii")
    else:
        header = re.sub(r"property uchar red\n", "", header)
    return "PLY header/body mismatch", how, header.encode() + body


# --- the mutant stream -----------------------------------------------------------------------

def _one(rng: random.Random, seed: str, data: bytes, k: int) -> Mutant:
    stem, suffix = seed.rsplit(".", 1)
    main = f"{stem}.{suffix}"
    files: dict[str, bytes] = {}
    roll = rng.random()
    if roll < 0.15:
        klass, (name, out) = "byte flips", byte_flip(rng, data)
    elif roll < 0.25:
        klass, (name, out) = "truncation", truncate(rng, data)
    elif suffix == "glb" and roll < 0.35:
        klass, (name, out) = "GLB chunk lie", chunk_lie(rng, data)
    elif suffix == "glb" and roll < 0.45:
        name, files, uri = image_uri(rng, data)
        klass, out = "bad image uri", textured(data, uri)
    elif suffix == "glb":
        klass, name, out = json_lie(rng, data)
    elif suffix == "obj":
        klass, name, out = obj_lie(rng, data)
    else:
        klass, name, out = ply_lie(rng, data)
    safe = re.sub(r"[^A-Za-z0-9_.=-]+", "_", name)[:60]  # a folder name
    return Mutant(f"{k:03d}-{stem}-{suffix}-{safe}", klass, seed, main, {main: out, **files})


def mutants(n: int, seed: int = 0, seeds: tuple[str, ...] = SEEDS,
            folder: Path = EXAMPLES) -> Iterator[Mutant]:
    """``n`` mutants, round-robin over the seeds, reproducible from ``seed``."""
    rng = random.Random(seed)
    data = {s: (folder / s).read_bytes() for s in seeds}
    for k in range(n):
        s = seeds[k % len(seeds)]
        yield _one(rng, s, data[s], k)


def write_mutant(m: Mutant, folder: Path) -> Path:
    """Write the mutant's files into ``folder``; the mesh's path."""
    folder.mkdir(parents=True, exist_ok=True)
    for name, data in m.files.items():
        (folder / name).write_bytes(data)
    return folder / m.main


CLASSES: tuple[str, ...] = ("byte flips", "truncation", "GLB chunk lie", "accessor lie",
                            "sparse lie", "node transform lie", "deep nesting", "huge numbers",
                            "non-finite values", "random JSON value", "bad image uri",
                            "OBJ index overflow", "OBJ tolerated", "OBJ/PLY text lie",
                            "PLY header/body mismatch")


def verdict(code: int | None, stderr: str, mesh: Path, out: Path, before: dict[str, str],
            validator_errors: int | None) -> str:
    """"ok" (exit 0, a validator-clean output), "rejected" (exit 2-6, one error line, nothing
    left), or what broke the contract. Beside a rejection's error line only our own warnings
    may come, which start with the input's path; a success may log pipeline warnings, but no
    error line and no Python warning. ``before``: file -> sha256 of the inputs."""
    if code is None:
        return "hang"
    if "Traceback" in stderr:
        return "traceback"
    if {n: _sha(mesh.parent / n) for n in before} != before:
        return "input changed"
    leftovers = sorted(p.name for p in out.parent.iterdir() if p != out) + sorted(
        p.name for p in mesh.parent.iterdir() if p.name not in before)
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith(("error:", "internal error:"))]
    foreign = [ln for ln in lines if ln not in errors and not ln.startswith(str(mesh))]
    if code == 0:  # warnings of the pipeline may come (one line each), errors may not
        if not out.is_file():
            return "exit 0, no output"
        if validator_errors:
            return "exit 0, invalid output"
        if errors or any("Warning:" in ln for ln in lines):
            return "error or Python warning on stderr"
        return "leftovers" if leftovers else "ok"
    if not 2 <= code <= 6:
        return f"exit {code}"
    if out.exists() or leftovers:
        return "output left behind"
    if len(errors) != 1 or foreign:
        return "not one error line"
    return "rejected"


def _sha(path: Path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else "missing"


def hashes(folder: Path, names) -> dict[str, str]:
    """file name -> sha256, for the input-unchanged check."""
    return {n: _sha(folder / n) for n in names}
