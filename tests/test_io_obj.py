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
