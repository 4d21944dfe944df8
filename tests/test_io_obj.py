"""OBJ reader: order, fan triangulation, materials, textures, speed on ICT."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from assets import OBJ_TEXT, make_obj, png_bytes
from toporig_cli.errors import InputError, MeshFormatError
from toporig_cli.io import load_asset
from toporig_cli.io.obj import parse_obj


def _naive(text: str) -> dict[str, list]:
    """Reference: per material, corner tuples in first-appearance order and fan triangles."""
    v, vt, out, mtl = [], [], {}, ""
    for line in text.splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "v":
            v.append([float(x) for x in parts[1:4]])
        elif parts[0] == "vt":
            vt.append([float(x) for x in parts[1:3]])
        elif parts[0] == "usemtl":
            mtl = parts[1]
        elif parts[0] == "f":
            prim = out.setdefault(mtl, {"keys": [], "tris": []})
            ids = []
            for c in parts[1:]:
                idx = [int(x) if x else 0 for x in (c.split("/") + ["", ""])[:3]]
                idx[0] = idx[0] - 1 if idx[0] > 0 else len(v) + idx[0]
                idx[1] = idx[1] - 1 if idx[1] > 0 else (len(vt) + idx[1] if idx[1] else -1)
                idx[2] = idx[2] - 1 if idx[2] > 0 else -1
                key = tuple(idx)
                if key not in prim["keys"]:
                    prim["keys"].append(key)
                ids.append(prim["keys"].index(key))
            for i in range(1, len(ids) - 1):
                prim["tris"].append([ids[0], ids[i], ids[i + 1]])
    return {"v": v, "vt": vt, "prims": out}


def test_matches_naive_reference(tmp_path):
    asset = load_asset(make_obj(tmp_path))
    ref = _naive(OBJ_TEXT)
    assert [p.name for p in asset.primitives] == list(ref["prims"])
    for p, (name, r) in zip(asset.primitives, ref["prims"].items()):
        keys = np.array(r["keys"])
        np.testing.assert_array_equal(p.source_index, keys[:, 0])
        np.testing.assert_array_equal(p.positions, np.array(ref["v"])[keys[:, 0]])
        np.testing.assert_array_equal(p.triangles, np.array(r["tris"]))
        vt = np.array(ref["vt"])[keys[:, 1]]
        np.testing.assert_allclose(p.uv, np.c_[vt[:, 0], 1 - vt[:, 1]])  # v flipped
        assert p.normals is not None and np.allclose(p.normals, [0, 0, 1])
        assert asset.materials[p.material].name == name


def test_seam_copies_and_quads(tmp_path):
    asset = load_asset(make_obj(tmp_path))
    skin, cloth = asset.primitives
    # 3 quads + 1 triangle in skin, 1 quad + 1 pentagon in cloth
    assert len(skin.triangles) == 7 and len(cloth.triangles) == 5
    # v 5 is used with vt 11 and vt 5 inside "cloth": two copies, same source vertex
    assert np.sum(cloth.source_index == 4) == 2
    # the negative index -9 (of 10 v) resolves to v 2
    assert 1 in cloth.source_index


def test_materials_and_texture(tmp_path):
    asset = load_asset(make_obj(tmp_path))
    skin, cloth = asset.materials
    assert skin.base_color == (0.9, 0.7, 0.6, 1.0)
    assert skin.texture == png_bytes(color=(10, 200, 30)) and skin.texture_mime == "image/png"
    assert skin.texture_name == "skin.png"
    assert cloth.base_color == (0.2, 0.3, 0.8, 0.5) and cloth.texture is None


def test_missing_mtl_and_texture_are_warnings(tmp_path, caplog):
    path = make_obj(tmp_path, mtl=None)
    asset = load_asset(path)
    assert [m.name for m in asset.materials] == ["skin", "cloth"]
    assert "not found" in caplog.text
    (tmp_path / "head.mtl").write_text("newmtl skin\nmap_Kd nothere.png\n")
    asset = load_asset(path)
    assert asset.materials[0].texture is None


@pytest.mark.parametrize("line", ["mtllib ../evil.mtl", "mtllib /etc/passwd"])
def test_mtllib_escaping_folder_is_refused(tmp_path, line):
    path = make_obj(tmp_path, text=OBJ_TEXT.replace("mtllib head.mtl", line))
    with pytest.raises(InputError, match="outside"):
        load_asset(path)


def test_texture_escaping_folder_is_refused(tmp_path):
    sub = tmp_path / "model"
    sub.mkdir()
    (tmp_path / "secret.png").write_bytes(png_bytes())
    path = make_obj(sub, mtl="newmtl skin\nmap_Kd ../secret.png\n")
    with pytest.raises(InputError, match="outside"):
        load_asset(path)


def test_non_png_texture_is_converted(tmp_path):
    from PIL import Image

    path = make_obj(tmp_path, mtl="newmtl skin\nmap_Kd -s 1 1 1 tex.bmp\n")
    Image.new("RGB", (2, 2), (1, 2, 3)).save(tmp_path / "tex.bmp")
    asset = load_asset(path)
    assert asset.materials[0].texture_mime == "image/png"
    assert asset.materials[0].texture[:4] == b"\x89PNG"


def test_faces_without_vt_vn_and_vertex_colors(tmp_path):
    text = ("v 0 0 0 1 0 0\nv 1 0 0 0 1 0\nv 0 1 0 0 0 1\nv 1 1 0 1 1 1\n"
            "f 1 2 4 3\n")
    p = tmp_path / "c.obj"
    p.write_text(text)
    asset = load_asset(p)
    prim = asset.primitives[0]
    assert prim.uv is None and prim.normals is None
    np.testing.assert_array_equal(prim.triangles, [[0, 1, 2], [0, 2, 3]])
    np.testing.assert_array_equal(prim.colors[:, :3], [[1, 0, 0], [0, 1, 0], [1, 1, 1],
                                                       [0, 0, 1]])


def test_parse_obj_bytes_directly():
    prims, names, libs = parse_obj(b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", Path("x.obj"))
    assert names == [""] and libs == [] and prims[0].triangles.tolist() == [[0, 1, 2]]


def test_bad_number_names_line(tmp_path):
    p = tmp_path / "b.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 x 0\nf 1 2 3\n")
    with pytest.raises(MeshFormatError, match=r"b\.obj:3: bad number"):
        load_asset(p)


def test_ict_loads_fast_and_keeps_v_order(ict_dir):
    path = ict_dir / "generic_neutral_mesh.obj"
    load_asset(path)  # warm the page cache
    t0 = time.process_time()  # CPU time: the 2 shared cores make wall time noisy
    asset = load_asset(path)
    elapsed = time.process_time() - t0
    assert elapsed < 1.0, elapsed
    src = np.concatenate([p.source_index for p in asset.primitives])
    assert len(np.unique(src)) == 26719
    v = np.array([ln.split()[1:4] for ln in path.read_text().splitlines()
                  if ln.startswith("v ")], float)
    for p in asset.primitives:
        np.testing.assert_array_equal(p.positions, v[p.source_index])


# --- tolerated quirks (issue 13): load, keep the vertex order, one warning line -------------

QUAD = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"


def _load_warned(tmp_path: Path, text: str, caplog) -> tuple:
    p = tmp_path / "q.obj"
    p.write_text(text)
    caplog.clear()
    with caplog.at_level("WARNING"):
        prim = load_asset(p).primitives[0]
    lines = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert all("\n" not in ln and "q.obj" in ln for ln in lines), lines
    return prim, lines


def test_dangling_normals_are_dropped_positions_and_uvs_kept(tmp_path, caplog):
    """An export whose vn lines were stripped: Blender and trimesh load it, so do we."""
    prim, lines = _load_warned(tmp_path, QUAD + "f 1/1/1 2/2/2 3/3/3 4/4/4\n", caplog)
    assert len(lines) == 1 and "vn" in lines[0] and "normals are dropped" in lines[0]
    assert prim.normals is None and prim.positions.tolist()[0] == [0, 0, 0]
    np.testing.assert_array_equal(prim.source_index, [0, 1, 2, 3])
    np.testing.assert_allclose(prim.uv, [[0, 1], [1, 1], [1, 0], [0, 0]])
    np.testing.assert_array_equal(prim.triangles, [[0, 1, 2], [0, 2, 3]])


def test_dangling_uvs_are_dropped_for_those_corners(tmp_path, caplog):
    prim, lines = _load_warned(tmp_path, QUAD + "f 1/1 2/2 3/9 4/4\n", caplog)
    assert len(lines) == 1 and "1 of 4 face corners use vt" in lines[0]
    np.testing.assert_array_equal(prim.source_index, [0, 1, 2, 3])
    np.testing.assert_allclose(prim.uv[[0, 1, 3]], [[0, 1], [1, 1], [0, 0]])


def test_negative_indices_and_continuations(tmp_path, caplog):
    prim, lines = _load_warned(tmp_path, QUAD + "f -4/-4 -3/-3 \\\n  -2/-2 -1/-1\n", caplog)
    assert lines == []
    np.testing.assert_array_equal(prim.source_index, [0, 1, 2, 3])
    np.testing.assert_array_equal(prim.triangles, [[0, 1, 2], [0, 2, 3]])


def test_repeated_polygon_vertices_are_dropped(tmp_path, caplog):
    """"1 2 2 3 4 1" is the quad 1 2 3 4; "1 1 2" has no area and goes, with one warning."""
    prim, lines = _load_warned(tmp_path, QUAD + "f 1 2 2 3 4 1\nf 1 1 2\n", caplog)
    assert len(lines) == 1 and "2 polygons repeat a vertex" in lines[0] and \
        "1 polygons left with fewer than 3" in lines[0]
    np.testing.assert_array_equal(prim.source_index, [0, 1, 2, 3])
    np.testing.assert_array_equal(prim.triangles, [[0, 1, 2], [0, 2, 3]])


@pytest.mark.parametrize("text, needle", [
    ("f 1 2 9223372036854775808\n", "face index 9223372036854775808 is out of range"),
    ("f 1/1 2/1 3/99999999999999999999\n", "out of range"),
    ("f 1 1 1\n", "no faces left"),
])
def test_malformed_faces_still_one_clear_error(tmp_path, text, needle):
    p = tmp_path / "bad.obj"
    p.write_text(QUAD + text)
    with pytest.raises(MeshFormatError, match=needle) as info:
        load_asset(p)
    assert "\n" not in str(info.value) and "bad.obj" in str(info.value)


@pytest.mark.parametrize("coord", ["1e39", "1e308", "-3.5e38"])
def test_coordinates_beyond_float32_are_refused_by_name(tmp_path, coord):
    """Not "all faces are degenerate" after a page of numpy overflow warnings."""
    p = tmp_path / "big.obj"
    p.write_text(QUAD.replace("v 1 0 0", f"v {coord} 0 0") + "f 1 2 3 4\n")
    with pytest.raises(MeshFormatError, match="beyond float32"):
        load_asset(p)
