"""PLY reader: ascii / binary LE / binary BE, colors, UVs, polygon lists, order."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from assets import make_ply, ply_mesh
from toporig_cli.io import load_asset


def _fan(polys):
    return np.array([[f[0], f[i], f[i + 1]] for f in polys for i in range(1, len(f) - 1)])


@pytest.mark.parametrize("encoding", ["ascii", "binary_little_endian", "binary_big_endian"])
def test_reads_every_encoding(tmp_path, encoding):
    pos, polys, colors, uv = ply_mesh()
    prim = load_asset(make_ply(tmp_path, encoding=encoding)).primitives[0]
    np.testing.assert_allclose(prim.positions, pos.astype(np.float32), rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(prim.triangles, _fan(polys))
    np.testing.assert_allclose(prim.colors, colors / 255.0)
    np.testing.assert_allclose(prim.uv, np.c_[uv[:, 0], 1 - uv[:, 1]], atol=1e-7)
    np.testing.assert_array_equal(prim.source_index, np.arange(len(pos)))


@pytest.mark.parametrize("encoding", ["ascii", "binary_little_endian"])
def test_uniform_quads_fast_path_and_trimesh_agree(tmp_path, encoding):
    path = make_ply(tmp_path, encoding=encoding, uniform=True)
    prim = load_asset(path).primitives[0]
    ref = trimesh.load(path, process=False, maintain_order=True)
    # trimesh drops the vertices no face uses (even with process=False); we keep all of them
    used = np.unique(prim.triangles)
    assert len(used) < len(prim.positions) == len(ply_mesh()[0])
    np.testing.assert_allclose(prim.positions[used], ref.vertices, rtol=1e-6, atol=1e-6)
    remap = np.full(len(prim.positions), -1)
    remap[used] = np.arange(len(used))
    assert {tuple(sorted(t)) for t in remap[prim.triangles]} == {tuple(sorted(t))
                                                                 for t in ref.faces}


def test_float_colors_and_normals(tmp_path):
    p = tmp_path / "f.ply"
    p.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty double x\nproperty double y\n"
                 "property double z\nproperty float nx\nproperty float ny\nproperty float nz\n"
                 "property float red\nproperty float green\nproperty float blue\n"
                 "property float texture_u\nproperty float texture_v\n"
                 "element face 1\nproperty list uchar uint vertex_index\nend_header\n"
                 "0 0 0 0 0 1 0.5 0.25 1 0 0\n1 0 0 0 0 1 1 1 1 1 0\n0 1 0 0 0 1 0 0 0 0 1\n"
                 "3 0 1 2\n")
    prim = load_asset(p).primitives[0]
    np.testing.assert_allclose(prim.colors[0], [0.5, 0.25, 1, 1])
    np.testing.assert_allclose(prim.normals, [[0, 0, 1]] * 3)
    np.testing.assert_allclose(prim.uv[:, 1], [1, 1, 0])


def test_extra_elements_are_skipped(tmp_path):
    pos, polys, _, _ = ply_mesh()
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(pos)}\n"
            "property float x\nproperty float y\nproperty float z\n"
            "element edge 2\nproperty int vertex1\nproperty int vertex2\n"
            f"element face {len(polys)}\nproperty list uchar int vertex_indices\n"
            "property uchar flags\nend_header\n").encode()
    import struct

    body = pos.astype("<f4").tobytes() + np.array([0, 1, 1, 2], "<i4").tobytes()
    body += b"".join(struct.pack("<B" + "i" * len(f) + "B", len(f), *f, 7) for f in polys)
    p = tmp_path / "e.ply"
    p.write_bytes(head + body)
    prim = load_asset(p).primitives[0]
    np.testing.assert_array_equal(prim.triangles, _fan(polys))


def _strip_ply(tmp_path, encoding: str, strips: list[list[int]], faces=()) -> object:
    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 2, 0], [1, 2, 0]], np.float32)
    head = (f"ply\nformat {encoding} 1.0\nelement vertex {len(pos)}\nproperty float x\n"
            "property float y\nproperty float z\n"
            + (f"element face {len(faces)}\nproperty list uchar int vertex_indices\n"
               if faces else "")
            + f"element tristrips {len(strips)}\nproperty list int int vertex_indices\n"
            "end_header\n")
    p = tmp_path / "strips.ply"
    if encoding == "ascii":
        body = "".join(" ".join(map(str, r)) + "\n" for r in pos)
        body += "".join(f"{len(f)} " + " ".join(map(str, f)) + "\n" for f in faces)
        body += "".join(f"{len(s)} " + " ".join(map(str, s)) + "\n" for s in strips)
        p.write_bytes(head.encode() + body.encode())
    else:
        body = pos.astype("<f4").tobytes()
        body += b"".join(np.array([len(f)], "u1").tobytes() + np.array(f, "<i4").tobytes()
                         for f in faces)
        body += b"".join(np.array([len(s), *s], "<i4").tobytes() for s in strips)
        p.write_bytes(head.encode() + body)
    return p


@pytest.mark.parametrize("encoding", ["ascii", "binary_little_endian"])
def test_tristrips_become_triangles_in_input_order(tmp_path, caplog, encoding):
    """Two strips joined by -1: triangle i of a strip is (v_i, v_i+1+i%2, v_i+2-i%2), so all
    keep the first one's winding; vertices stay in file order."""
    p = _strip_ply(tmp_path, encoding, [[0, 1, 2, 3, -1, 2, 3, 4, 5]])
    prim = load_asset(p).primitives[0]
    np.testing.assert_array_equal(prim.triangles, [[0, 1, 2], [1, 3, 2], [2, 3, 4], [3, 5, 4]])
    np.testing.assert_array_equal(prim.source_index, np.arange(6))
    normals = np.cross(*(prim.positions[prim.triangles[:, k]] - prim.positions[
        prim.triangles[:, 0]] for k in (1, 2)))
    assert (normals[:, 2] > 0).all()
    assert not [r for r in caplog.records if r.levelname == "WARNING"]


def test_tristrip_stitching_degenerates_dropped_with_one_warning(tmp_path, caplog):
    p = _strip_ply(tmp_path, "ascii", [[0, 1, 2, 3, 3, 2, 2, 3, 4, 5]], faces=[[0, 1, 2]])
    with caplog.at_level("WARNING"):
        prim = load_asset(p).primitives[0]
    warned = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert len(warned) == 1 and "tristrips" in warned[0] and "dropped" in warned[0]
    assert prim.triangles[0].tolist() == [0, 1, 2]  # the face element comes first
    tri = prim.triangles
    assert tri[1:].tolist() == [[0, 1, 2], [1, 3, 2], [2, 3, 4], [3, 5, 4]]
    assert ((tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])).all()
