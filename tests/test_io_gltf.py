"""glTF/GLB reader: transforms, quantization, sparse, strips, textures, skins."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from assets import GltfBuilder, cylinder, head_nodes, make_glb, png_bytes, split_cylinder
from toporig_cli.errors import UnsupportedFeature
from toporig_cli.io import load_asset
from toporig_cli.io.gltf import dequantize, node_matrix


def test_primitives_in_file_order_with_world(tmp_path):
    asset = load_asset(make_glb(tmp_path))
    assert asset.format == "glb"
    assert [(p.mesh_index, p.primitive_index) for p in asset.primitives] == [(0, 0), (0, 1),
                                                                             (1, 0)]
    halves = split_cylinder()
    for p, (pos, uv, nrm, tri) in zip(asset.primitives, halves):
        np.testing.assert_array_equal(p.positions, pos.astype(np.float32))
        np.testing.assert_array_equal(p.uv, uv.astype(np.float32))
        np.testing.assert_array_equal(p.triangles, tri)
        np.testing.assert_allclose(p.normals, nrm.astype(np.float32))
    _, head, cap = head_nodes()
    np.testing.assert_allclose(asset.primitives[2].world, cap)
    assert asset.primitives[2].normals is None
    assert asset.materials[0].texture == png_bytes() and asset.materials[1].name == "cloth"
    assert asset.document.meshes[0].name == "head"  # the pygltflib document


def test_trs_matches_matrix():
    q = np.array([0.1, 0.7, -0.2, 0.5])
    q /= np.linalg.norm(q)
    m = node_matrix({"translation": [1, 2, 3], "rotation": q.tolist(), "scale": [2, 3, 4]})
    from scipy.spatial.transform import Rotation

    want = np.eye(4)
    want[:3, :3] = Rotation.from_quat(q).as_matrix() @ np.diag([2, 3, 4])
    want[:3, 3] = [1, 2, 3]
    np.testing.assert_allclose(m, want, atol=1e-12)
    np.testing.assert_allclose(node_matrix({"matrix": want.T.reshape(-1).tolist()}), want)


def test_quantized_attributes(tmp_path):
    asset = load_asset(make_glb(tmp_path, quantized=True))
    pos, uv, nrm, _ = split_cylinder()[0]
    p = asset.primitives[0]
    np.testing.assert_array_equal(p.positions, np.round(pos * 1000))  # int16, not normalized
    np.testing.assert_allclose(p.uv, np.round(uv * 65535) / 65535)  # uint16 normalized
    np.testing.assert_allclose(p.normals, np.maximum(np.round(nrm * 127) / 127, -1))
    plain = load_asset(make_glb(tmp_path, "plain.glb")).primitives[0]
    np.testing.assert_allclose(p.world_positions(), plain.world_positions(), atol=2e-3)


def test_dequantize_spec_values():
    np.testing.assert_allclose(dequantize(np.array([-128, -127, 0, 127]), 5120), [-1, -1, 0, 1])
    np.testing.assert_allclose(dequantize(np.array([0, 255]), 5121), [0, 1])
    np.testing.assert_allclose(dequantize(np.array([-32768, 32767]), 5122), [-1, 1])
    np.testing.assert_allclose(dequantize(np.array([65535]), 5123), [1])


def test_sparse_accessor(tmp_path):
    asset = load_asset(make_glb(tmp_path, sparse=True))
    pos = split_cylinder()[1][0]
    np.testing.assert_array_equal(asset.primitives[1].positions, pos.astype(np.float32))


def test_external_and_data_uri_textures(tmp_path):
    ext = load_asset(make_glb(tmp_path, "e.gltf", texture="external", binary=False))
    assert ext.format == "gltf" and ext.materials[0].texture == png_bytes()
    data = load_asset(make_glb(tmp_path, "d.glb", texture="data"))
    assert data.materials[0].texture == png_bytes()


def test_data_uri_buffer(tmp_path):
    b = GltfBuilder()
    pos, uv, _, tri = cylinder(4, 2, 0, 0.5)
    b.doc["meshes"] = [{"primitives": [{"attributes": {"POSITION": b.accessor(pos, "VEC3",
                                                                              minmax=True)},
                                        "indices": b.accessor(tri.reshape(-1), "SCALAR", 5123,
                                                              target=34963)}]}]
    b.doc["nodes"] = [{"mesh": 0}]
    js, _ = b.gltf(bin_name=None)
    p = tmp_path / "inline.gltf"
    p.write_bytes(js)
    asset = load_asset(p)
    np.testing.assert_array_equal(asset.primitives[0].triangles, tri)


def test_strips_and_fans(tmp_path):
    b = GltfBuilder()
    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 2, 0]], float)
    acc = b.accessor(pos, "VEC3", minmax=True)
    b.doc["meshes"] = [{"primitives": [{"attributes": {"POSITION": acc}, "mode": 5},
                                       {"attributes": {"POSITION": acc}, "mode": 6}]}]
    b.doc["nodes"] = [{"mesh": 0}]
    p = tmp_path / "s.glb"
    p.write_bytes(b.glb())
    strip, fan = load_asset(p).primitives
    # glTF spec: p_i = {v_i, v_(i+1+i%2), v_(i+2-i%2)}
    np.testing.assert_array_equal(strip.triangles, [[0, 1, 2], [1, 3, 2], [2, 3, 4]])
    np.testing.assert_array_equal(fan.triangles, [[1, 2, 0], [2, 3, 0], [3, 4, 0]])


def test_points_are_unsupported(tmp_path):
    b = GltfBuilder()
    acc = b.accessor(np.eye(3), "VEC3", minmax=True)
    b.doc["meshes"] = [{"primitives": [{"attributes": {"POSITION": acc}, "mode": 0}]}]
    b.doc["nodes"] = [{"mesh": 0}]
    p = tmp_path / "pts.glb"
    p.write_bytes(b.glb())
    with pytest.raises(UnsupportedFeature, match="points or lines"):
        load_asset(p)


def test_draco_is_unsupported(tmp_path):
    p = make_glb(tmp_path, "d.gltf", binary=False)
    doc = json.loads(p.read_text())
    doc["extensionsRequired"] = ["KHR_draco_mesh_compression"]
    p.write_text(json.dumps(doc))
    with pytest.raises(UnsupportedFeature, match="Draco"):
        load_asset(p)


def test_skinned_mesh_uses_bind_pose(tmp_path):
    asset = load_asset(make_glb(tmp_path, skin=True))
    doc = asset.meta["gltf_json"]
    assert "skins" in doc and asset.primitives[0].world.shape == (4, 4)
    # joint0 is a child of root with identity IBM -> rest world = world(joint0) = world(root)
    root = node_matrix(doc["nodes"][0])
    np.testing.assert_allclose(asset.primitives[0].world, root, atol=1e-12)


def test_first_instancing_node_wins(tmp_path):
    p = make_glb(tmp_path, "i.gltf", binary=False)
    doc = json.loads(p.read_text())
    doc["nodes"].append({"name": "second", "mesh": 1, "translation": [9, 9, 9]})
    doc["scenes"][0]["nodes"].append(len(doc["nodes"]) - 1)
    p.write_text(json.dumps(doc))
    asset = load_asset(p)
    assert len(asset.primitives) == 3  # mesh 1 once, from its first node
    _, _, cap = head_nodes()
    np.testing.assert_allclose(asset.primitives[2].world, cap)


def test_gltf_external_bin(tmp_path):
    p = make_glb(tmp_path, "x.gltf", binary=False)
    assert Path(tmp_path / "x.bin").is_file()
    assert len(load_asset(p).primitives) == 3
