"""The smooth stand-in surface of low-poly heads (landmarks.smooth) and its use by the renderer."""

from __future__ import annotations

import numpy as np
import trimesh

from toporig_cli.landmarks.camera import Camera
from toporig_cli.landmarks.render import RayTarget, render
from toporig_cli.landmarks.smooth import SMOOTH_BELOW, loop_subdivide


def _sphere(subdivisions: int = 1) -> tuple[np.ndarray, np.ndarray]:
    s = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.asarray(s.vertices), np.asarray(s.faces, np.int64)


def test_loop_step_smooths_a_sphere_and_maps_children_to_parents():
    v, f = _sphere()
    sub = loop_subdivide(v, f)
    assert sub.faces.shape == (4 * len(f), 3) and len(sub.vertices) == len(v) + len(f) * 3 // 2
    # Loop's limit of an icosphere is round: the new vertices spread less in radius than the
    # midpoints of the input edges do
    r = np.linalg.norm(sub.vertices, axis=1)
    mid = np.linalg.norm(0.5 * (v[f[:, 0]] + v[f[:, 1]]), axis=1)
    assert np.ptp(r) < 0.5 * (1.0 - mid.min())
    # every child corner lies, in its parent, where the linear 1-to-4 split puts it
    tri = v[f[sub.parent]]
    corners = np.einsum("fkc,fcd->fkd", sub.corners, tri)
    np.testing.assert_allclose(corners[0::4, 0], v[f[:, 0]])
    np.testing.assert_allclose(corners[3::4, 0], 0.5 * (v[f[:, 0]] + v[f[:, 1]]))
    np.testing.assert_allclose(sub.corners.sum(2), 1.0)
    face, bary = sub.to_parent(np.array([1, 6]), np.array([[1.0, 0, 0], [0, 0.5, 0.5]]))
    np.testing.assert_array_equal(face, [0, 1])
    np.testing.assert_allclose(bary, [[0.5, 0.5, 0.0], [0.0, 0.25, 0.75]])


def test_open_flat_mesh_stays_flat_with_its_border_on_the_border():
    g = np.stack(np.meshgrid(np.arange(4.0), np.arange(4.0)), -1).reshape(-1, 2)
    v = np.c_[g, np.zeros(len(g))]
    q = np.array([[i * 4 + j, i * 4 + j + 1, i * 4 + j + 5, i * 4 + j + 4]
                  for i in range(3) for j in range(3)])
    f = np.r_[q[:, [0, 1, 2]], q[:, [0, 2, 3]]]
    sub = loop_subdivide(v, f)
    np.testing.assert_allclose(sub.vertices[:, 2], 0.0)
    assert sub.vertices[:, :2].min() == 0.0 and sub.vertices[:, :2].max() == 3.0
    side = np.flatnonzero((v[:, 0] == 0) & (v[:, 1] > 0) & (v[:, 1] < 3))
    np.testing.assert_allclose(sub.vertices[side], v[side])  # a straight crease stays put


def test_smooth_target_renders_the_stand_in_on_the_input_triangles():
    v, f = _sphere(1)
    cam = Camera.look_at([0.0, 0.0, 6.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0], fov_deg=30.0,
                         width=96, height=96)
    flat, smooth = RayTarget(v, f), RayTarget(v, f, smooth=True)
    assert flat.subdivision is None and smooth.subdivision is not None
    a, b = render(None, None, cam, target=flat), render(None, None, cam, target=smooth)
    assert b.hit_face.max() < len(f)  # hits reported on the input mesh
    np.testing.assert_allclose(b.hit_bary.sum(1), 1.0)
    # the stand-in is rounder: its normals follow the sphere more closely than the input's
    pts_a = np.einsum("nk,nkc->nc", a.hit_bary, v[f[a.hit_face]])
    pts_b = np.einsum("nk,nkc->nc", b.hit_bary, v[f[b.hit_face]])
    dev = [np.degrees(np.arccos(np.clip(np.einsum("nc,nc->n", r.hit_normal,
                                                   p / np.linalg.norm(p, axis=1)[:, None]),
                                        -1, 1))).mean() for r, p in ((a, pts_a), (b, pts_b))]
    assert dev[1] < dev[0]
    # landmark lifting still hits the input surface
    o, d = cam.pixel_rays(np.array([[48.0, 48.0]]))
    face, bary, hit = smooth.intersect(o, d)
    np.testing.assert_allclose(hit, bary @ v[f[face[0]]], atol=1e-6)


def test_dense_meshes_are_rendered_as_they_are():
    v, f = _sphere(6)
    assert len(f) >= SMOOTH_BELOW
    assert RayTarget(v, f, smooth=True).subdivision is None
