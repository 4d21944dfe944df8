"""Every bad-input case gets a typed error naming the file; the CLI prints one line, no
traceback, and exits non-zero. Each case changes one thing in a small valid file."""

from __future__ import annotations

import base64
import json
import os
import re
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from assets import make_glb, make_obj, make_ply
from toporig_cli.core.weld import weld
from toporig_cli.errors import InputError, MeshFormatError, UnsupportedFeature
from toporig_cli.io import MAX_INPUT_BYTES, load_asset

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from fuzz_mutants import json_paths, read_glb, write_glb  # noqa: E402

TRI_OBJ = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n"


def _obj(tmp_path: Path, text: str, name: str = "m.obj") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _gltf_doc(tmp_path: Path) -> tuple[Path, dict]:
    p = make_glb(tmp_path, "g.gltf", binary=False, texture="external")
    return p, json.loads(p.read_text())


def _rewrite(p: Path, doc: dict) -> Path:
    p.write_text(json.dumps(doc))
    return p


def _raises(exc: type, match: str, path: Path, **kw) -> str:
    with pytest.raises(exc, match=match) as info:
        load_asset(path, **kw)
    msg = str(info.value)
    assert "\n" not in msg and path.stem in msg, msg
    return msg


# --- files -------------------------------------------------------------------------------

def test_missing_file(tmp_path):
    _raises(InputError, "not found", tmp_path / "nope.glb")


def test_unknown_extension(tmp_path):
    _raises(InputError, "unknown extension '.stl'", _obj(tmp_path, TRI_OBJ, "m.stl"))


def test_directory_instead_of_file(tmp_path):
    (tmp_path / "d.obj").mkdir()
    _raises(InputError, "not a regular file", tmp_path / "d.obj")


def test_over_size_limit(tmp_path, monkeypatch):
    p = make_glb(tmp_path)
    _raises(InputError, "over the 100-byte limit", p, max_bytes=100)
    monkeypatch.setenv("TOPORIG_MAX_INPUT_BYTES", "100")
    _raises(InputError, "limit", p)
    monkeypatch.setenv("TOPORIG_MAX_INPUT_BYTES", "lots")
    with pytest.raises(InputError, match="whole number"):
        load_asset(p)
    assert MAX_INPUT_BYTES == 2 * 1024**3


def test_external_buffer_over_size_limit(tmp_path):
    p, _ = _gltf_doc(tmp_path)
    with open(tmp_path / "g.bin", "ab") as fh:  # longer than byteLength is allowed
        fh.write(b"\0" * 10 * p.stat().st_size)
    _raises(InputError, "buffer 0.*limit", p, max_bytes=2 * p.stat().st_size)


# --- GLB / glTF --------------------------------------------------------------------------

def test_glb_bad_magic(tmp_path):
    p = make_glb(tmp_path)
    p.write_bytes(b"junk" + p.read_bytes()[4:])
    _raises(MeshFormatError, "not a GLB", p)


@pytest.mark.parametrize("keep", [7, 30, -50])
def test_glb_truncated(tmp_path, keep):
    p = make_glb(tmp_path)
    data = p.read_bytes()
    p.write_bytes(data[:keep])
    _raises(MeshFormatError, "truncated", p)


def test_glb_truncated_with_fixed_header(tmp_path):
    """The header length agrees with the cut file, but the BIN chunk is short."""
    p = make_glb(tmp_path)
    data = bytearray(p.read_bytes()[:-64])
    struct.pack_into("<I", data, 8, len(data))
    p.write_bytes(bytes(data))
    _raises(MeshFormatError, "truncated", p)


def test_gltf_corrupt_json(tmp_path):
    p, _ = _gltf_doc(tmp_path)
    p.write_text(p.read_text()[:-20])
    _raises(MeshFormatError, "corrupt glTF JSON", p)


def test_gltf_not_gltf(tmp_path):
    p, _ = _gltf_doc(tmp_path)
    p.write_text('{"hello": 1}')
    _raises(MeshFormatError, "no 'asset'", p)


def test_gltf_version_1(tmp_path):
    p, doc = _gltf_doc(tmp_path)
    doc["asset"]["version"] = "1.0"
    _raises(UnsupportedFeature, "version 1.0", _rewrite(p, doc))


def test_gltf_short_bin_file(tmp_path):
    p, _ = _gltf_doc(tmp_path)
    b = tmp_path / "g.bin"
    b.write_bytes(b.read_bytes()[:100])
    _raises(MeshFormatError, "truncated buffer 0", p)


def test_gltf_accessor_out_of_bounds(tmp_path):
    p, doc = _gltf_doc(tmp_path)
    doc["accessors"][0]["count"] = 10**6
    _raises(MeshFormatError, "truncated data", _rewrite(p, doc))


def test_gltf_missing_bin_file(tmp_path):
    p, _ = _gltf_doc(tmp_path)
    (tmp_path / "g.bin").unlink()
    _raises(InputError, "not found", p)


@pytest.mark.parametrize("uri", ["../g.bin", "/etc/passwd", "sub/../../g.bin",
                                 "..%2Fg.bin"])
def test_buffer_uri_escaping_folder(tmp_path, uri):
    sub = tmp_path / "in"
    sub.mkdir()
    p, doc = _gltf_doc(sub)
    shutil.copy(sub / "g.bin", tmp_path / "g.bin")
    doc["buffers"][0]["uri"] = uri
    _raises(InputError, "outside the file's folder", _rewrite(p, doc))


def test_image_uri_escaping_folder(tmp_path):
    sub = tmp_path / "in"
    sub.mkdir()
    p, doc = _gltf_doc(sub)
    doc["images"][0]["uri"] = "../../tex.png"
    _raises(InputError, "image 0 uri.*outside", _rewrite(p, doc))


def test_symlink_escaping_folder(tmp_path):
    sub = tmp_path / "in"
    sub.mkdir()
    p, doc = _gltf_doc(sub)
    (tmp_path / "secret.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    os.symlink(tmp_path / "secret.png", sub / "link.png")
    doc["images"][0]["uri"] = "link.png"
    _raises(InputError, "outside", _rewrite(p, doc))


def test_bad_base64_buffer(tmp_path):
    p, doc = _gltf_doc(tmp_path)
    doc["buffers"][0]["uri"] = "data:application/octet-stream;base64,@@not base64@@"
    _raises(MeshFormatError, "undecodable base64 data: URI", _rewrite(p, doc))


def test_bad_base64_image(tmp_path):
    p, doc = _gltf_doc(tmp_path)
    doc["images"][0]["uri"] = "data:image/png;base64,iVBORw0KGgo=" + "%%%"
    _raises(MeshFormatError, "image 0 has an undecodable", _rewrite(p, doc))


def test_truncated_base64_buffer(tmp_path):
    p, doc = _gltf_doc(tmp_path)
    blob = (tmp_path / "g.bin").read_bytes()
    doc["buffers"][0]["uri"] = ("data:application/octet-stream;base64," +
                                base64.b64encode(blob).decode()[:-41])
    _raises(MeshFormatError, "data: URI|truncated", _rewrite(p, doc))


def test_gltf_no_meshes(tmp_path):
    p, doc = _gltf_doc(tmp_path)
    doc["nodes"] = [{"name": "empty"}]
    doc["scenes"] = [{"nodes": [0]}]
    _raises(MeshFormatError, "empty", _rewrite(p, doc))


def test_gltf_index_out_of_range(tmp_path):
    p = make_glb(tmp_path, "i.gltf", binary=False)
    doc = json.loads(p.read_text())
    blob = bytearray((tmp_path / "i.bin").read_bytes())
    acc = doc["accessors"][doc["meshes"][1]["primitives"][0]["indices"]]
    view = doc["bufferViews"][acc["bufferView"]]
    struct.pack_into("<I", blob, view["byteOffset"], 999)
    (tmp_path / "i.bin").write_bytes(bytes(blob))
    _raises(MeshFormatError, "vertex index.*only 21 vertices", p)


def test_gltf_nan_position(tmp_path):
    p = make_glb(tmp_path, "n.gltf", binary=False)
    doc = json.loads(p.read_text())
    blob = bytearray((tmp_path / "n.bin").read_bytes())
    view = doc["bufferViews"][doc["accessors"][0]["bufferView"]]
    struct.pack_into("<f", blob, view["byteOffset"] + 4, float("nan"))
    (tmp_path / "n.bin").write_bytes(bytes(blob))
    _raises(MeshFormatError, "NaN/inf", p)


def test_gltf_node_cycle(tmp_path):
    p, doc = _gltf_doc(tmp_path)
    doc["nodes"][3]["children"] = [0]
    _raises(MeshFormatError, "appears twice", _rewrite(p, doc))


# --- what the output cannot represent is refused at load time, by file and field (issue 15) -

NAN, INF = float("nan"), float("inf")


@pytest.mark.parametrize("node, key, value, needle", [
    (0, "rotation", [NAN, 0, 0, 1], "/nodes/0/rotation/0 is nan"),
    (1, "translation", [0, NAN, 0], "/nodes/1/translation/1 is nan"),
    (3, "matrix", [NAN] + [0.0] * 15, "/nodes/3/matrix/0 is nan"),
    (0, "scale", [INF, 1, 1], "/nodes/0/scale/0 is inf"),
    (0, "scale", [1e308, 1, 1], "nodes[0].scale"),
    (0, "rotation", [0, 0, 0, 0], "nodes[0].rotation has length 0"),
    (3, "matrix", [0.0] * 15 + [1.0], "nodes[3].matrix is degenerate"),
    (3, "matrix", [1.0] * 16, "nodes[3].matrix is not an affine"),
])
def test_gltf_bad_node_transforms(tmp_path, node, key, value, needle):
    p, doc = _gltf_doc(tmp_path)
    doc["nodes"][node][key] = value
    _raises(MeshFormatError, re.escape(needle), _rewrite(p, doc))


@pytest.mark.parametrize("edit, needle", [
    (lambda d: d["accessors"][0].update(componentType="5126"), "accessors[0].componentType"),
    (lambda d: d["accessors"][2].update(componentType=5121),
     "TEXCOORD_0 (accessor 2) holds unsigned byte components"),
    (lambda d: d["accessors"][2].update(componentType=5121, normalized="yes"),
     "accessors[2].normalized"),
    (lambda d: d["accessors"][3].update(type="VEC3"), "indices (accessor 3)"),
    (lambda d: d["accessors"][0].update(max=[INF, 1, 1]), "/accessors/0/max/0 is inf"),
    (lambda d: d["accessors"][0].update(max=[9.0, 9.0, 9.0]), "declares max"),
    (lambda d: d["meshes"][0]["primitives"][0]["attributes"].update(COLOR_0=0),
     "COLOR_0 holds values from"),
    (lambda d: d["bufferViews"][0].update(byteStride=6), "bufferViews[0].byteStride"),
    (lambda d: d["accessors"][0].update(byteOffset=2), "accessors[0].byteOffset"),
])
def test_gltf_accessor_lies(tmp_path, edit, needle):
    p, doc = _gltf_doc(tmp_path)
    edit(doc)
    _raises(MeshFormatError, re.escape(needle), _rewrite(p, doc))


@pytest.mark.parametrize("edit, needle", [
    (lambda d: d["meshes"][0]["primitives"][0].update(material=2**63), "primitives[0].material"),
    (lambda d: d["textures"][0].update(source=5), "textures[0].source"),
    (lambda d: d["nodes"][0]["children"].append(99), "nodes[0].children[2]"),
    (lambda d: d["meshes"][0]["primitives"][0].update(mode=9), "primitives[0].mode"),
])
def test_gltf_unresolved_references(tmp_path, edit, needle):
    """An index to nothing would be copied into the output, which the validator refuses."""
    p, doc = _gltf_doc(tmp_path)
    edit(doc)
    _raises(MeshFormatError, re.escape(needle), _rewrite(p, doc))


@pytest.mark.parametrize("uri, needle", [(".", "names a folder"), ("sub", "names a folder"),
                                         ("gone.png", "not found")])
def test_gltf_image_uri_that_is_no_file(tmp_path, uri, needle):
    p, doc = _gltf_doc(tmp_path)
    (tmp_path / "sub").mkdir()
    doc["images"][0]["uri"] = uri
    _raises(InputError, needle, _rewrite(p, doc))


@pytest.mark.parametrize("depth", [100, 1500, 100_000])
def test_gltf_deep_nesting(tmp_path, depth):
    """A RecursionError in the parser (or later, in a copy) must never escape."""
    p, doc = _gltf_doc(tmp_path)
    doc["extras"] = "DEEP"
    p.write_text(json.dumps(doc).replace('"DEEP"', "[" * depth + "]" * depth))
    _raises(MeshFormatError, "nested", p)


def test_gltf_moderate_nesting_is_fine(tmp_path):
    p, doc = _gltf_doc(tmp_path)
    doc["extras"] = "DEEP"
    p.write_text(json.dumps(doc).replace('"DEEP"', '{"a":' * 40 + "1" + "}" * 40))
    assert load_asset(p).num_triangles


# --- OBJ ---------------------------------------------------------------------------------

def test_obj_binary_garbage(tmp_path):
    p = tmp_path / "g.obj"
    p.write_bytes(b"\x00\x01\x02garbage" * 10)
    _raises(MeshFormatError, "not a text OBJ", p)


def test_obj_truncated_mid_face(tmp_path):
    p = make_obj(tmp_path)
    text = p.read_text()
    p.write_text(text[: text.rindex("f 4/4/1") + 9])  # "f 4/4/1 8" -> 2 corners
    _raises(MeshFormatError, "needs at least 3", p)


def test_obj_not_an_obj(tmp_path):
    _raises(MeshFormatError, "not an OBJ", _obj(tmp_path, "hello world\nthis is text\n"))


def test_obj_bad_number(tmp_path):
    _raises(MeshFormatError, r"m\.obj:2: bad number", _obj(tmp_path, TRI_OBJ.replace(
        "v 1 0 0", "v 1 0 zero")))


def test_obj_bad_corner(tmp_path):
    _raises(MeshFormatError, "bad face corner", _obj(tmp_path, TRI_OBJ.replace("f 1 2 3",
                                                                               "f 1 2 a")))


def test_obj_empty(tmp_path):
    _raises(MeshFormatError, "empty", _obj(tmp_path, "# nothing here\n"))


def test_obj_point_cloud(tmp_path):
    _raises(MeshFormatError, "point cloud", _obj(tmp_path, "v 0 0 0\nv 1 0 0\nv 0 1 0\n"))


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf"])
def test_obj_non_finite(tmp_path, bad):
    _raises(MeshFormatError, "NaN/inf", _obj(tmp_path, TRI_OBJ.replace("v 0 1 0",
                                                                        f"v 0 {bad} 0")))


@pytest.mark.parametrize("face", ["f 1 2 99", "f 1 2 -99", "f 0 1 2", "f 1/1 2/1 -9/1"])
def test_obj_index_out_of_range(tmp_path, face):
    text = TRI_OBJ.replace("f 2 4 3", face) + ("vt 0 0\n" if "/" in face else "")
    _raises(MeshFormatError, "index", _obj(tmp_path, text))


def test_obj_all_faces_degenerate(tmp_path):
    _raises(MeshFormatError, "all 2 faces are degenerate",
            _obj(tmp_path, "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\nf 3 2 1\n"))


def test_obj_some_faces_degenerate_are_kept_but_not_welded(tmp_path):
    p = _obj(tmp_path, TRI_OBJ + "v 1 0 0\nf 2 5 3\n")  # v5 == v2: collapses on weld
    asset = load_asset(p)
    assert asset.num_triangles == 3 and asset.meta["degenerate_faces"] == 1
    assert len(weld(asset).faces) == 2


# --- PLY ---------------------------------------------------------------------------------

def test_ply_no_magic(tmp_path):
    p = make_ply(tmp_path)
    p.write_bytes(b"plx" + p.read_bytes()[3:])
    _raises(MeshFormatError, "not a PLY", p)


def test_ply_no_end_header(tmp_path):
    p = make_ply(tmp_path)
    p.write_bytes(p.read_bytes().replace(b"end_header", b"end_hexder"))
    _raises(MeshFormatError, "end_header", p)


@pytest.mark.parametrize("encoding", ["binary_little_endian", "ascii"])
def test_ply_truncated(tmp_path, encoding):
    p = make_ply(tmp_path, encoding=encoding)
    data = p.read_bytes()
    p.write_bytes(data[: len(data) - 40] if encoding != "ascii" else
                  b"\n".join(data.split(b"\n")[:-5]))
    _raises(MeshFormatError, "truncated", p)


def test_ply_bad_header_line(tmp_path):
    p = make_ply(tmp_path)
    p.write_bytes(p.read_bytes().replace(b"property float s", b"property quad s"))
    _raises(MeshFormatError, r"head\.ply:\d+: bad property line", p)


def test_ply_point_cloud(tmp_path):
    p = tmp_path / "pc.ply"
    p.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                 "property float z\nend_header\n0 0 0\n1 0 0\n0 1 0\n")
    _raises(MeshFormatError, "point cloud", p)


def test_ply_empty(tmp_path):
    p = tmp_path / "e.ply"
    p.write_text("ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
                 "property float z\nelement face 0\nproperty list uchar int vertex_indices\n"
                 "end_header\n")
    _raises(MeshFormatError, "empty", p)


def test_ply_index_out_of_range_and_inf(tmp_path):
    base = ("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
            "property float z\nelement face 1\nproperty list uchar int vertex_indices\n"
            "end_header\n0 0 0\n1 0 0\n0 1 0\n")
    p = tmp_path / "r.ply"
    p.write_text(base + "3 0 1 7\n")
    _raises(MeshFormatError, "vertex index", p)
    p.write_text(base.replace("0 1 0\n", "0 inf 0\n") + "3 0 1 2\n")
    _raises(MeshFormatError, "NaN/inf", p)


# --- the real console script -------------------------------------------------------------

def _toporig(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    exe = shutil.which("toporig") or str(Path(sys.executable).parent / "toporig")
    return subprocess.run([exe, *args], capture_output=True, text=True, timeout=120,
                          env={**os.environ, **(env or {})})


def _one_line_error(proc: subprocess.CompletedProcess, needle: str) -> None:
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr + proc.stdout
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], proc.stderr


def _main(args: list[str], capsys, monkeypatch,
          env: dict | None = None) -> tuple[int, str, str]:
    """Run the console script's ``main()`` in-process: (exit code, stdout, stderr)."""
    from toporig_cli.cli.app import main

    for key, value in (env or {}).items():
        monkeypatch.setenv(key, value)
    monkeypatch.setattr(sys, "argv", ["toporig", *args])
    code = 0
    try:
        main()
    except SystemExit as exc:
        code = int(exc.code or 0)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.mark.parametrize("case", ["missing", "truncated", "escape", "extension", "limit",
                                  "point_cloud", "bad_data_uri"])
def test_cli_bad_inputs_one_line(tmp_path, capsys, monkeypatch, case):
    p = make_glb(tmp_path)
    env = None
    if case == "missing":
        target, needle = tmp_path / "missing.glb", "not found"
    elif case == "truncated":
        target, needle = tmp_path / "cut.glb", "truncated"
        target.write_bytes(p.read_bytes()[:300])
    elif case in ("escape", "bad_data_uri"):
        sub = tmp_path / "in"
        sub.mkdir()
        target, doc = _gltf_doc(sub)
        doc["buffers"][0]["uri"] = ("../../etc/passwd" if case == "escape" else
                                    "data:application/octet-stream;base64,###")
        _rewrite(target, doc)
        needle = "outside" if case == "escape" else "undecodable"
    elif case == "extension":
        target, needle = _obj(tmp_path, TRI_OBJ, "m.stl"), "unknown extension"
    elif case == "limit":
        target, needle, env = p, "limit", {"TOPORIG_MAX_INPUT_BYTES": "10"}
    else:
        target, needle = _obj(tmp_path, "v 0 0 0\n"), "point cloud"
    code, _, err = _main(["validate", str(target)], capsys, monkeypatch, env)
    assert code != 0 and "Traceback" not in err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0] and target.name in lines[0], err


def test_console_script_one_line_no_traceback(tmp_path):
    """The real ``toporig`` executable (slow to start: it imports every command)."""
    cut = tmp_path / "cut.glb"
    cut.write_bytes(make_glb(tmp_path).read_bytes()[:300])
    _one_line_error(_toporig("validate", str(cut)), "truncated")


def test_cli_validate_good_file_passes(tmp_path, capsys, monkeypatch):
    from toporig_cli.export.validate import ValidatorMissing, find_validator

    try:
        find_validator()
    except ValidatorMissing as exc:
        pytest.skip(str(exc))
    code, out, err = _main(["validate", str(make_glb(tmp_path))], capsys, monkeypatch)
    assert code == 0, err
    assert "0 errors" in out and "toporig reads it: 3 primitives" in out


# --- robustness: random damage never escapes as an untyped exception ---------------------

def test_damaged_json_gives_typed_errors(tmp_path):
    import random

    from toporig_cli.errors import ToporigError
    from toporig_cli.export.gltf import write_gltf

    src = make_glb(tmp_path, "f.gltf", binary=False, existing_target=True, skin=True)
    original = json.loads(src.read_text())
    paths = [p for p in json_paths(original) if p[0] != "buffers"]
    values = [-1, 10**9, "x", None, [], {}, 1.5, True, [1, 2], {"a": 1}, 0]
    rng = random.Random(0)
    for _ in range(150):
        doc = json.loads(json.dumps(original))
        where = rng.choice(paths)
        node = doc
        for key in where[:-1]:
            node = node[key]
        node[where[-1]] = rng.choice(values)
        src.write_text(json.dumps(doc))
        try:
            asset = load_asset(src)
            write_gltf(asset, [np.ones((1, len(p.positions), 3)) for p in asset.primitives],
                       ["t"], tmp_path / "o.glb")
        except ToporigError:
            pass


@pytest.mark.parametrize("kind", ["glb", "obj", "ply"])
def test_damaged_bytes_give_typed_errors(tmp_path, kind):
    from toporig_cli.errors import ToporigError

    src = {"glb": make_glb, "obj": make_obj, "ply": make_ply}[kind](tmp_path)
    original = src.read_bytes()
    rng = np.random.default_rng(0)
    for it in range(60):
        data = bytearray(original)
        if it % 3 == 0:
            for _ in range(int(rng.integers(1, 6))):
                data[int(rng.integers(len(data)))] = int(rng.integers(256))
        elif it % 3 == 1:
            data = data[: int(rng.integers(len(data)))]
        else:
            at = int(rng.integers(len(data)))
            data[at:at] = rng.integers(0, 256, int(rng.integers(1, 10))).astype(np.uint8).tobytes()
        src.write_bytes(bytes(data))
        try:
            load_asset(src)
        except ToporigError:
            pass


# --- the whole command: one line, right exit code, nothing left behind ----------------------

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _glb_with(tmp_path: Path, name: str, edit) -> Path:
    """examples/head.glb with its JSON edited."""
    doc, blob = read_glb((EXAMPLES / "head.glb").read_bytes())
    edit(doc)
    p = tmp_path / name
    p.write_bytes(write_glb(doc, blob))
    return p


def _need_validator():
    from toporig_cli.export.validate import ValidatorMissing, find_validator

    try:
        find_validator()
    except ValidatorMissing as exc:
        pytest.skip(str(exc))


@pytest.mark.parametrize("case", ["ply_endian", "obj_1e308"])
def test_console_script_no_numpy_warnings(tmp_path, case):
    """Bad numbers are refused in one line by the real executable: no RuntimeWarning lines
    before it, and the reason is the numbers, not "all faces are degenerate"."""
    if case == "ply_endian":
        src = make_ply(tmp_path, encoding="binary_little_endian")
        src.write_bytes(src.read_bytes().replace(b"binary_little_endian", b"binary_big_endian",
                                                 1))
        needle = src.name
    else:
        src = _obj(tmp_path, TRI_OBJ.replace("v 1 0 0", "v 1e308 0 0"))
        needle = "beyond float32"
    proc = _toporig("validate", str(src))
    assert proc.returncode == 2, proc.stderr
    _one_line_error(proc, needle)
    assert "degenerate" not in proc.stderr and "Warning" not in proc.stderr


def test_rig_output_failing_the_validator_as_its_input_does(tmp_path, capsys, monkeypatch):
    """The reader lets a material factor of 2 through and the rig keeps the material as it is,
    so the output fails the validator as the input does: it is deleted, and the one line (exit
    2) says the input fails, naming the first validator error. The same output from an input
    that passes would be our bug (exit 4)."""
    from toporig_cli.errors import ExportError, InputError
    from toporig_cli.export.validate import reject_output

    _need_validator()
    src = _glb_with(tmp_path, "bright.glb", lambda d: d["materials"][0].setdefault(
        "pbrMetallicRoughness", {}).update(baseColorFactor=[2, 2, 2, 1]))
    out = tmp_path / "out" / "rigged.glb"
    out.parent.mkdir()
    code, _, err = _main(["rig", str(src), "-o", str(out), "--no-mouth", "--no-gaze",
                          "--controls", "jawOpen"], capsys, monkeypatch)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1, err
    assert f"{src}: the input itself fails the glTF validator (output deleted): " \
        "VALUE_NOT_IN_RANGE at /materials/0" in lines[0]
    assert "+2 more, see --verbose" in lines[0]
    assert list(out.parent.iterdir()) == []
    for source, kind in ((EXAMPLES / "head.glb", ExportError), (None, ExportError),
                         (src, InputError)):
        copy = tmp_path / "copy.glb"
        shutil.copy(src, copy)
        exc = reject_output([copy], source)
        assert type(exc) is kind and not copy.exists()
        assert "VALUE_NOT_IN_RANGE at /materials/0" in str(exc)


def test_batch_summary_one_line_per_head(tmp_path, capsys, monkeypatch):
    """A folder of good and bad heads: each head is one row at 80 columns, however long its
    reason; the finished output is kept, the failed ones leave nothing."""
    _need_validator()
    heads = tmp_path / "a folder with a rather long name for the summary table"
    heads.mkdir()
    shutil.copy(EXAMPLES / "head.glb", heads / "good.glb")
    (heads / "cut.glb").write_bytes((EXAMPLES / "head.glb").read_bytes()[:5000])
    _obj(heads, "v 0 0 0\nv 1 0 0\nv 0 1 0\n", "points.obj")
    _glb_with(heads, "bright.glb", lambda d: d["materials"][0].setdefault(
        "pbrMetallicRoughness", {}).update(baseColorFactor=[2, 2, 2, 1]))
    out = tmp_path / "out"
    from toporig_cli.cli.common import console

    monkeypatch.setattr(console, "width", 80)
    code, stdout, err = _main(["rig", str(heads), "--out-dir", str(out), "--no-mouth",
                               "--no-gaze", "--controls", "jawOpen"], capsys, monkeypatch)
    assert code == 1 and "3 of 4 failed" in err
    table = stdout[stdout.index("toporig rig"):].splitlines()
    assert all(len(ln) <= 80 for ln in table), stdout
    for name in ("good.glb", "cut.glb", "points.obj", "bright.glb"):
        assert sum(ln.startswith(f"│ {name} ") for ln in table) == 1, stdout
    assert len(table) == 1 + 3 + 4 + 1, stdout  # title, head rule/names/rule, 4 rows, bottom
    assert "│ good.glb " in stdout and "ok: 1 targets" in stdout
    assert sorted(p.name for p in out.iterdir()) == ["good_rigged.glb"]


def test_ply_body_longer_than_its_header(tmp_path):
    """A header whose x became a double reads the body wrongly: refuse, do not rig garbage."""
    p = make_ply(tmp_path)
    data = p.read_bytes()
    p.write_bytes(data + b"\x01\x02\x03\x04")
    _raises(MeshFormatError, "more than its header declares", p)
    p.write_bytes(data + b"\n")  # a trailing newline is no disagreement
    assert load_asset(p).num_triangles


# --- a head too big for this machine ----------------------------------------------------

def test_head_too_big_for_memory_is_refused_in_one_line(tmp_path, capsys, monkeypatch):
    """Refused before any work, rather than killed by the system halfway with no message."""
    from toporig_cli.core import memory

    monkeypatch.delenv(memory.SKIP_ENV, raising=False)
    monkeypatch.setattr(memory, "available_bytes", lambda: 200 * 1024**2)
    head = Path(__file__).resolve().parents[1] / "examples" / "head.glb"
    out = tmp_path / "rigged.glb"
    code, _, err = _main(["rig", str(head), "-o", str(out)], capsys, monkeypatch)
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert code == InputError.exit_code and "Traceback" not in err
    assert len(lines) == 1 and "head.glb" in lines[0] and "GiB to rig" in lines[0], err
    assert "decimate" in lines[0] and len(lines[0]) < 200
    assert not out.exists() and not list(tmp_path.iterdir())


def test_rig_memory_estimate_covers_the_measured_peaks(monkeypatch):
    from toporig_cli.core import memory

    gib = 1024**3
    for vertices, measured in ((52_502, 0.84 * gib), (211_000, 1.85 * gib),
                               (844_000, 5.33 * gib)):
        assert measured <= memory.rig_peak_bytes(vertices) <= 1.25 * measured
    monkeypatch.delenv(memory.SKIP_ENV, raising=False)
    with pytest.raises(InputError, match="set TOPORIG_SKIP_MEMORY_CHECK=1"):
        memory.check_rig_memory(10**6, "scan.ply", available=gib)
    memory.check_rig_memory(10**5, "scan.ply", available=2 * gib)
    with pytest.raises(InputError):  # four rigs side by side share the 2 GiB
        memory.check_rig_memory(10**5, "scan.ply", available=2 * gib, share=4)
    monkeypatch.setenv(memory.SKIP_ENV, "1")
    memory.check_rig_memory(10**6, "scan.ply", available=gib)
