"""core/weld.py: seams merge, distinct points stay apart, components, scatter."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from assets import make_glb, make_obj
from toporig_cli.core.asset import Asset, Primitive
from toporig_cli.core.weld import face_components, merge_coincident, weld
from toporig_cli.io import load_asset


def _asset(*prims: Primitive) -> Asset:
    return Asset(path=Path("mem.obj"), format="obj", primitives=list(prims))


def test_uv_seam_and_primitive_border_copies_merge(tmp_path):
    asset = load_asset(make_glb(tmp_path))
    w = weld(asset)
    head = asset.primitives[0].world_positions(), asset.primitives[1].world_positions()
    # the cylinder has 8 x 4 distinct positions; the head's two primitives hold 20 + 20
    assert len(head[0]) + len(head[1]) == 40
    head_welded = np.unique(np.concatenate(w.corner_maps[:2]))
    assert len(head_welded) == 32
    # every copy maps to a welded vertex at its own position
    for p, m in zip(asset.primitives, w.corner_maps):
        np.testing.assert_allclose(w.vertices[m], p.world_positions(), atol=1e-9)
    assert len(w.faces) == asset.num_triangles  # nothing collapsed
    assert set(w.face_primitive.tolist()) == {0, 1, 2}


def test_distinct_points_do_not_merge():
    pos = np.array([[0, 0, 0], [1e-3, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    labels = merge_coincident(pos, tolerance=1e-6)
    assert len(np.unique(labels)) == 4
    labels = merge_coincident(np.r_[pos, pos[:1] + 1e-9], tolerance=1e-6)
    assert labels[4] == labels[0] and len(np.unique(labels)) == 4


def test_tolerance_is_relative_to_size():
    pos = np.array([[0, 0, 0], [1e-3, 0, 0], [1000, 0, 0]], float)
    labels = merge_coincident(pos, tolerance=1e-5)  # diag 1000 -> radius 0.01
    assert labels[0] == labels[1] != labels[2]


def test_components():
    tri = np.array([[0, 1, 2], [1, 3, 2], [4, 5, 6]])
    labels = face_components(8, tri)
    assert labels[0] == labels[3] != labels[4]
    assert len(np.unique(labels)) == 3  # vertex 7 is on its own
    asset = _asset(Primitive(positions=np.r_[np.eye(3), np.eye(3) + 5],
                             triangles=np.array([[0, 1, 2], [3, 4, 5]])))
    assert weld(asset).num_components == 2


def test_obj_seam_copies_share_welded_vertex_and_scatter(tmp_path):
    asset = load_asset(make_obj(tmp_path))
    w = weld(asset)
    src = np.concatenate([p.source_index for p in asset.primitives])
    welded = np.concatenate(w.corner_maps)
    # same OBJ v <=> same welded vertex (the test OBJ has no coincident distinct v)
    for v in np.unique(src):
        assert len(np.unique(welded[src == v])) == 1
    values = np.arange(len(w.vertices) * 3, dtype=float).reshape(1, -1, 3)
    for p, part in zip(asset.primitives, w.scatter(values)):
        assert part.shape == (1, len(p.positions), 3)
    flat = np.concatenate([x[0] for x in w.scatter(values)])
    for v in np.unique(src):
        rows = flat[src == v]
        assert (rows == rows[0]).all()


def test_collapsed_faces_are_dropped():
    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0]], float)
    asset = _asset(Primitive(positions=pos, triangles=np.array([[0, 1, 2], [0, 1, 3]])))
    w = weld(asset)
    assert len(w.vertices) == 3 and len(w.faces) == 1
