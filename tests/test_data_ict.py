"""ICT loader: vectorized OBJ reading, fan triangulation, the cache, named parts."""

from __future__ import annotations

import numpy as np
import pytest

from toporig_cli.controls import ICT_NAMES
from toporig_cli.data.ict import (NUM_VERTICES, fan_triangulate, load_ict, read_obj_polygons,
                                  read_obj_vertices)
from toporig_cli.errors import DataError

TINY_OBJ = """# tiny
mtllib x.mtl
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
v 2 0 0
vt 0 0
vt 1 0
vt 1 1
vt 0 1
vt 0.5 0.5
usemtl a
f 1/1 2/2 3/3 4/4
f 2/2 5/5 3/3
"""


def test_obj_reader_keeps_v_order_and_polygons(tmp_path):
    p = tmp_path / "t.obj"
    p.write_text(TINY_OBJ)
    v = read_obj_vertices(p)
    assert v.shape == (5, 3) and v[4].tolist() == [2.0, 0.0, 0.0]
    polys, puv, uv = read_obj_polygons(p)
    assert polys.tolist() == [[0, 1, 2, 3], [1, 4, 2, -1]]
    assert puv[0].tolist() == [0, 1, 2, 3] and uv.shape == (5, 2)
    tris, src = fan_triangulate(polys)
    assert tris.tolist() == [[0, 1, 2], [0, 2, 3], [1, 4, 2]] and src.tolist() == [0, 0, 1]


def test_obj_reader_rejects_bad_vertex_line(tmp_path):
    p = tmp_path / "bad.obj"
    p.write_text(TINY_OBJ.replace("v 1 1 0", "v 1 1"))
    with pytest.raises(DataError, match="3 coordinates"):
        read_obj_vertices(p)


def test_load_ict(ict_dir, tmp_path, monkeypatch):
    monkeypatch.setenv("TOPORIG_CACHE", str(tmp_path))
    m = load_ict(ict_dir)
    assert m.neutral.shape == (NUM_VERTICES, 3) and m.neutral.dtype == np.float64
    assert m.expressions.shape == (len(ICT_NAMES), NUM_VERTICES, 3)
    assert m.expressions.dtype == np.float32
    assert m.identity_modes.shape == (100, NUM_VERTICES, 3)
    assert m.triangles.max() == NUM_VERTICES - 1 and m.landmarks68.shape == (68,)
    # jawOpen moves the chin down, eyeballs never move for the learned controls
    jaw = m.expression("jawOpen")
    assert jaw[m.landmarks68[8], 1] < -1.0
    assert np.abs(m.expressions[:, m.part_mask("eyeballs")]).max() == 0.0
    assert m.part_mask("face", "head_neck").sum() == 11248
    cached = list((tmp_path / "ict-cache").glob("*.npz"))
    assert len(cached) == 1
    again = load_ict(ict_dir)  # from the cache
    np.testing.assert_array_equal(again.expressions, m.expressions)
    with pytest.raises(KeyError):
        m.part_mask("tail")
