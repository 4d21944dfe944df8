"""Round trips through export/gltf.py on assets the tests build (tests/assets.py)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

import readback
from assets import head_nodes, make_glb, make_obj, make_ply, png_bytes
from toporig_cli.core.weld import weld
from toporig_cli.errors import ExportError
from toporig_cli.export.gltf import ExtraPrimitive, write_gltf
from toporig_cli.io import load_asset

NAMES = ["jawOpen", "eyeBlink_L"]


def _node_ok() -> bool:
    from toporig_cli.export.validate import ValidatorMissing, find_validator

    try:
        find_validator()
    except ValidatorMissing:
        return False
    return True


needs_validator = pytest.mark.skipif(not _node_ok(), reason="node or the gltf-validator npm "
                                     "package is missing (npm ci --prefix tools/validator)")


def _zero_targets(asset):
    return [np.zeros((len(NAMES), len(p.positions), 3)) for p in asset.primitives]


def _assert_validates(path: Path) -> None:
    if not _node_ok():
        return
    from toporig_cli.export.validate import issue_rows, validate_gltf

    report = validate_gltf(path)
    errors = [r for r in issue_rows(report) if r[0] == "error"]
    assert report["issues"]["numErrors"] == 0, errors


@pytest.fixture(params=["glb", "obj", "ply"])
def source(request, tmp_path):
    if request.param == "glb":
        return make_glb(tmp_path)
    if request.param == "obj":
        return make_obj(tmp_path)
    return make_ply(tmp_path)


def _input_arrays(asset, p_index):
    """What the output must reproduce for one primitive: raw input data as float32/int."""
    p = asset.primitives[p_index]
    if asset.format in ("glb", "gltf"):
        g = readback.load(asset.path)
        return readback.primitive(g, p.mesh_index, p.primitive_index)
    out = {"POSITION": p.positions.astype(np.float32), "indices": p.triangles}
    if p.uv is not None:
        out["TEXCOORD_0"] = p.uv.astype(np.float32)
    return out


def test_zero_targets_round_trip(source, tmp_path):
    original = source.read_bytes()
    asset = load_asset(source)
    out = tmp_path / "out" / "rigged.glb"
    out.parent.mkdir()
    write_gltf(asset, _zero_targets(asset), NAMES, out)
    g = readback.load(out)
    for i, p in enumerate(asset.primitives):
        mi, pi = (p.mesh_index, p.primitive_index) if asset.format == "glb" else (0, i)
        got = readback.primitive(g, mi, pi)
        want = _input_arrays(asset, i)
        np.testing.assert_array_equal(got["POSITION"], want["POSITION"])
        np.testing.assert_array_equal(got["indices"], want["indices"])
        if "TEXCOORD_0" in want:
            np.testing.assert_array_equal(got["TEXCOORD_0"], want["TEXCOORD_0"])
        n_old = len(want.get("targets", []))
        assert len(got["targets"]) == n_old + len(NAMES)
        for t in got["targets"][n_old:]:
            assert not t["POSITION"].any()
    # names through pygltflib; every primitive of a mesh has as many targets as names
    for mesh in g.meshes:
        names = mesh.extras["targetNames"]
        assert names[-len(NAMES):] == NAMES and mesh.weights == [0.0] * len(names)
        assert all(len(p.targets) == len(names) for p in mesh.primitives)
    # the same through trimesh, which applies no processing with process=False
    scene = trimesh.load(out, process=False)
    geoms = list(scene.geometry.values())
    assert len(geoms) == len(asset.primitives)
    for geom, p in zip(geoms, asset.primitives):
        np.testing.assert_array_equal(geom.vertices, p.positions.astype(np.float32))
        np.testing.assert_array_equal(geom.faces, p.triangles)
        assert geom.metadata["targetNames"][-len(NAMES):] == NAMES
    # and through our own reader (world matrices, uvs)
    again = load_asset(out)
    for a, b in zip(asset.primitives, again.primitives):
        np.testing.assert_allclose(a.world, b.world, atol=1e-6)
        if a.uv is not None:
            np.testing.assert_array_equal(b.uv, a.uv.astype(np.float32))
    _assert_validates(out)
    assert source.read_bytes() == original  # the input is untouched


def test_world_deltas_become_local_deltas(source, tmp_path):
    """Random welded displacements: every primitive's written delta is inv(L) @ world delta,
    identical on all split copies of a welded vertex (checked in world space)."""
    asset = load_asset(source)
    w = weld(asset)
    rng = np.random.default_rng(1)
    world = rng.normal(size=(len(NAMES), len(w.vertices), 3)) * 0.01
    out = tmp_path / "r.glb"
    write_gltf(asset, w.scatter(world), NAMES, out, welded=w)
    g = readback.load(out)
    n_old = 0  # make_glb() has no existing targets by default
    per_prim_world = []
    for i, p in enumerate(asset.primitives):
        mi, pi = (p.mesh_index, p.primitive_index) if asset.format == "glb" else (0, i)
        targets = readback.primitive(g, mi, pi)["targets"][n_old:]
        local = np.stack([t["POSITION"] for t in targets]).astype(np.float64)
        want = world[:, w.corner_maps[i]] @ np.linalg.inv(p.world[:3, :3]).T
        np.testing.assert_allclose(local, want, rtol=1e-5, atol=1e-7)
        per_prim_world.append(local @ p.world[:3, :3].T)
    # copies agree: gather back to welded vertices from every primitive
    for i, m in enumerate(w.corner_maps):
        np.testing.assert_allclose(per_prim_world[i], world[:, m], atol=1e-6)


def test_single_welded_vertex_on_all_split_copies(tmp_path):
    """A displacement of the welded vertex with the most copies shows on every copy, in every
    primitive's frame, and nowhere else; the target is sparse."""
    for src in (make_glb(tmp_path), make_obj(tmp_path)):
        asset = load_asset(src)
        w = weld(asset)
        copies = np.bincount(np.concatenate(w.corner_maps), minlength=len(w.vertices))
        v = int(np.argmax(copies))
        assert copies[v] >= 2
        d = np.zeros((2, len(w.vertices), 3))
        d[0, v] = [0.01, -0.02, 0.03]
        out = tmp_path / f"{src.stem}_{src.suffix[1:]}_one.glb"
        write_gltf(asset, w.scatter(d), NAMES, out, welded=w)
        g = readback.load(out)
        hits = 0
        for i, p in enumerate(asset.primitives):
            mi, pi = (p.mesh_index, p.primitive_index) if asset.format == "glb" else (0, i)
            prim = g.meshes[mi].primitives[pi]
            tgt = readback.primitive(g, mi, pi)["targets"][0]["POSITION"]
            mine = np.flatnonzero(w.corner_maps[i] == v)
            want = np.linalg.inv(p.world[:3, :3]) @ d[0, v]
            for j in mine:
                np.testing.assert_allclose(tgt[j], want, rtol=1e-6, atol=1e-8)
            others = np.setdiff1d(np.arange(len(tgt)), mine)
            assert not tgt[others].any()
            hits += len(mine)
            acc = g.accessors[prim.targets[0]["POSITION"]]
            if len(mine):
                assert acc.sparse is not None and acc.sparse.count == len(mine)
            # target 1 is all zeros: an accessor without data
            acc1 = g.accessors[prim.targets[1]["POSITION"]]
            assert acc1.bufferView is None and acc1.sparse is None
        assert hits == copies[v]
        _assert_validates(out)


def test_nested_transforms_are_read(tmp_path):
    asset = load_asset(make_glb(tmp_path))
    _, head_world, cap_world = head_nodes()
    np.testing.assert_allclose(asset.primitives[0].world, head_world, atol=1e-12)
    np.testing.assert_allclose(asset.primitives[1].world, head_world, atol=1e-12)
    np.testing.assert_allclose(asset.primitives[2].world, cap_world, atol=1e-12)


def test_input_document_kept_and_targets_appended(tmp_path):
    src = make_glb(tmp_path, existing_target=True, skin=True, texture="external")
    asset = load_asset(src)
    out = tmp_path / "out.glb"
    w = weld(asset)
    d = np.zeros((2, len(w.vertices), 3))
    d[1, :5] = 0.01
    write_gltf(asset, w.scatter(d), NAMES, out, welded=w)
    before = json.loads(json.dumps(asset.meta["gltf_json"]))
    g = readback.load(out)
    after = readback.raw_json(out)
    for key in ("nodes", "scenes", "materials", "samplers", "textures", "skins",
                "extensionsUsed"):
        assert after[key] == before[key], key
    head = after["meshes"][0]
    assert head["extras"]["targetNames"] == ["jawOpen_existing", *NAMES]
    assert head["extras"]["author"] == "tests"
    assert head["weights"] == [0.25, 0.0, 0.0]
    for prim_before, prim_after in zip(before["meshes"][0]["primitives"], head["primitives"]):
        assert prim_after["targets"][0] == prim_before["targets"][0]
        assert prim_after["attributes"] == prim_before["attributes"]
        assert len(prim_after["targets"]) == 3
    cap = after["meshes"][1]
    assert cap["extras"]["targetNames"] == NAMES and len(cap["primitives"][0]["targets"]) == 2
    # the external texture is now embedded; the weights animation is padded to 3 targets
    assert "uri" not in after["images"][0] and after["images"][0]["mimeType"] == "image/png"
    img = after["images"][0]["bufferView"]
    bv = g.bufferViews[img]
    assert g.binary_blob()[bv.byteOffset:bv.byteOffset + bv.byteLength] == (
        tmp_path / "tex.png").read_bytes()
    sampler = after["animations"][0]["samplers"][0]
    np.testing.assert_array_equal(readback.accessor(g, sampler["output"])[:, 0],
                                  [0, 0, 0, 1, 0, 0])
    np.testing.assert_array_equal(readback.accessor(g, sampler["input"])[:, 0], [0, 1])
    # existing target data is unchanged
    np.testing.assert_array_equal(readback.primitive(g, 0, 0)["targets"][0]["POSITION"],
                                  readback.primitive(readback.load(src), 0, 0)["targets"][0]
                                  ["POSITION"])
    # trimesh sees the names too
    scene = trimesh.load(out, process=False)
    assert scene.geometry["head"].metadata["targetNames"] == ["jawOpen_existing", *NAMES]
    _assert_validates(out)


def test_normal_deltas_written_and_consistent(tmp_path):
    asset = load_asset(make_glb(tmp_path))
    w = weld(asset)
    d = np.zeros((2, len(w.vertices), 3))
    d[0] = w.vertices * [0.0, 0.2, 0.0]  # stretch in y
    d[0, :, 0] += 0.1 * w.vertices[:, 1] ** 2  # bend: normals change
    out = tmp_path / "n.glb"
    write_gltf(asset, w.scatter(d), NAMES, out, welded=w)
    g = readback.load(out)
    got = [readback.primitive(g, p.mesh_index, p.primitive_index)["targets"]
           for p in asset.primitives]
    assert "NORMAL" in got[0][0] and "NORMAL" not in got[2][0]  # cap has no normals
    assert np.abs(got[0][0]["NORMAL"]).max() > 1e-3
    assert not got[0][1]["NORMAL"].any()
    # split copies across the two head primitives (same frame) get the same NORMAL delta
    m0, m1 = w.corner_maps[0], w.corner_maps[1]
    common = np.intersect1d(m0, m1)
    assert len(common)
    for v in common:
        np.testing.assert_allclose(got[0][0]["NORMAL"][np.argmax(m0 == v)],
                                   got[1][0]["NORMAL"][np.argmax(m1 == v)], atol=1e-6)
    _assert_validates(out)


def test_quantized_input_gets_float_targets(tmp_path):
    asset = load_asset(make_glb(tmp_path, quantized=True))
    p0 = asset.primitives[0]
    assert abs(np.linalg.norm(p0.world[:3, 0]) - 2e-3) < 1e-12  # scale 1e-3 under a 2x root
    w = weld(asset)
    d = np.full((2, len(w.vertices), 3), 0.001)
    out = tmp_path / "q.glb"
    write_gltf(asset, w.scatter(d), NAMES, out, welded=w)
    g = readback.load(out)
    prim = g.meshes[0].primitives[0]
    assert g.accessors[prim.attributes.POSITION].componentType == 5122
    acc = g.accessors[prim.targets[0]["POSITION"]]
    assert acc.componentType == 5126
    local = readback.accessor(g, prim.targets[0]["POSITION"])
    np.testing.assert_allclose(local @ p0.world[:3, :3].T, d[0, w.corner_maps[0]], rtol=1e-5)
    assert "KHR_mesh_quantization" in readback.raw_json(out)["extensionsRequired"]
    _assert_validates(out)


def test_sparse_input_and_gltf_output(tmp_path):
    src = make_glb(tmp_path, sparse=True, texture="data")
    asset = load_asset(src)
    out = tmp_path / "o" / "head.gltf"
    out.parent.mkdir()
    files = write_gltf(asset, _zero_targets(asset), NAMES, out)
    assert files == [out, out.with_suffix(".bin")]
    again = load_asset(out)
    for a, b in zip(asset.primitives, again.primitives):
        np.testing.assert_array_equal(b.positions, a.positions.astype(np.float32))
        np.testing.assert_array_equal(b.triangles, a.triangles)
    assert again.materials[0].texture == png_bytes()
    _assert_validates(out)


def test_obj_materials_and_texture(tmp_path):
    asset = load_asset(make_obj(tmp_path))
    out = tmp_path / "o.glb"
    write_gltf(asset, _zero_targets(asset), NAMES, out)
    doc = readback.raw_json(out)
    mats = doc["materials"]
    assert [m["name"] for m in mats] == ["skin", "cloth"]
    assert mats[0]["pbrMetallicRoughness"]["baseColorFactor"] == [0.9, 0.7, 0.6, 1.0]
    assert mats[1]["alphaMode"] == "BLEND"
    assert len(doc["images"]) == 1
    again = load_asset(out)
    assert again.materials[0].texture == (tmp_path / "textures" / "skin.png").read_bytes()
    _assert_validates(out)


def test_extra_primitives_carry_targets(tmp_path):
    asset = load_asset(make_glb(tmp_path))
    ball = trimesh.creation.icosphere(1, radius=0.2)
    deltas = np.zeros((2, len(ball.vertices), 3))
    deltas[0, :, 2] = 0.05
    extra = ExtraPrimitive(name="eyeball_L", positions=ball.vertices, triangles=ball.faces,
                           deltas=deltas, color=(1, 1, 1, 1), normals=ball.vertex_normals)
    out = tmp_path / "x.glb"
    write_gltf(asset, _zero_targets(asset), NAMES, out, extra_primitives=[extra])
    g = readback.load(out)
    doc = readback.raw_json(out)
    mesh = doc["meshes"][-1]
    assert mesh["extras"]["targetNames"] == NAMES and mesh["weights"] == [0.0, 0.0]
    assert doc["nodes"][-1]["mesh"] == len(doc["meshes"]) - 1
    assert len(doc["nodes"]) - 1 in doc["scenes"][0]["nodes"]
    got = readback.primitive(g, len(doc["meshes"]) - 1, 0)
    np.testing.assert_allclose(got["targets"][0]["POSITION"], deltas[0], atol=1e-7)
    np.testing.assert_array_equal(got["indices"], ball.faces)
    _assert_validates(out)


def test_refuses_to_overwrite_input(tmp_path):
    src = make_glb(tmp_path)
    asset = load_asset(src)
    data = src.read_bytes()
    with pytest.raises(ExportError, match="overwrite"):
        write_gltf(asset, _zero_targets(asset), NAMES, src)
    assert src.read_bytes() == data
    gsrc = make_glb(tmp_path, "g.gltf", binary=False)
    gasset = load_asset(gsrc)
    with pytest.raises(ExportError, match="overwrite"):
        write_gltf(gasset, _zero_targets(gasset), NAMES, tmp_path / "g.gltf")
    with pytest.raises(ExportError, match="overwrite"):  # its g.bin would be replaced
        write_gltf(gasset, _zero_targets(gasset), NAMES, tmp_path / "g.bin.gltf".replace(
            ".bin.gltf", ".gltf"))


def test_bad_target_shapes(tmp_path):
    asset = load_asset(make_obj(tmp_path))
    bad = _zero_targets(asset)
    bad[0] = bad[0][:, :-1]
    with pytest.raises(ExportError, match="shape"):
        write_gltf(asset, bad, NAMES, tmp_path / "b.glb")
    with pytest.raises(ExportError, match="unique"):
        write_gltf(asset, _zero_targets(asset), ["a", "a"], tmp_path / "b.glb")
    assert not (tmp_path / "b.glb").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_ict_export_speed(ict_dir, tmp_path):
    import time

    asset = load_asset(ict_dir / "generic_neutral_mesh.obj")
    w = weld(asset)
    d = np.zeros((52, len(w.vertices), 3))
    d[:, :2000] = 0.01
    t0 = time.perf_counter()
    write_gltf(asset, w.scatter(d), [f"t{i}" for i in range(52)], tmp_path / "ict.glb", welded=w)
    assert time.perf_counter() - t0 < 10


def test_dense_targets_on_request(tmp_path):
    asset = load_asset(make_glb(tmp_path))
    w = weld(asset)
    d = np.zeros((2, len(w.vertices), 3))
    d[0, 0] = 0.1
    out = tmp_path / "dense.glb"
    write_gltf(asset, w.scatter(d), NAMES, out, welded=w, sparse=False)
    g = readback.load(out)
    for mesh in g.meshes:
        for prim in mesh.primitives:
            for tgt in prim.targets:
                acc = g.accessors[tgt["POSITION"]]
                assert acc.sparse is None and acc.bufferView is not None
    _assert_validates(out)


@needs_validator
def test_validator_started_before_its_file(tmp_path):
    """``PendingValidation`` starts node before the file exists and reports on it once written,
    as ``validate_gltf`` does; a missing file is one InputError, and a cancelled or abandoned
    validator leaves no process behind."""
    from toporig_cli.errors import InputError
    from toporig_cli.export.validate import PendingValidation, validate_gltf

    asset = load_asset(make_glb(tmp_path))
    out = tmp_path / "later.glb"
    pending = PendingValidation()
    write_gltf(asset, _zero_targets(asset), NAMES, out)
    report = pending.report(out)
    assert report["issues"]["numErrors"] == 0
    assert report["uri"] == "later.glb"
    assert report["issues"] == validate_gltf(out)["issues"]
    with pytest.raises(InputError, match="not found"):
        PendingValidation().report(tmp_path / "missing.glb")
    with PendingValidation() as abandoned:
        pass
    assert abandoned.proc.returncode is not None
