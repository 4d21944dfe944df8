"""The CPU ray-cast renderer: camera maths, buffers against analytic answers, shading, speed."""

from __future__ import annotations

import time

import numpy as np
import pytest

from toporig_cli.errors import InputError
from toporig_cli.landmarks.camera import Camera, frame_mesh, head_frame
from toporig_cli.landmarks.render import RayTarget, render, render_heatmap_colors, sample_texture

# a unit square in the z = 0 plane, facing +z, as two triangles
QUAD_V = np.array([[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [1.0, 1.0, 0.0], [-1.0, 1.0, 0.0]])
QUAD_F = np.array([[0, 1, 2], [0, 2, 3]])


def front_camera(size: int = 64) -> Camera:
    return Camera.look_at([0.0, 0.0, 5.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0], fov_deg=40.0,
                          width=size, height=size)


def test_project_inverts_rays():
    cam = Camera.look_at([3.0, 2.0, 7.0], [0.1, -0.2, 0.3], [0.0, 1.0, 0.0], fov_deg=30.0,
                         width=80, height=60)
    rng = np.random.default_rng(0)
    pix = rng.uniform([0, 0], [80, 60], (50, 2))
    o, d = cam.pixel_rays(pix)
    pts = o + d * rng.uniform(1.0, 10.0, (50, 1))
    np.testing.assert_allclose(cam.project(pts), pix, atol=1e-9)
    # the full grid of rays goes through pixel centres, row-major
    o, d = cam.rays()
    assert d.shape == (80 * 60, 3)
    np.testing.assert_allclose(cam.project(o[:2] + d[:2]), [[0.5, 0.5], [1.5, 0.5]], atol=1e-9)


def test_look_at_orientation():
    cam = front_camera()
    # world +x is image right, world +y is image up (smaller v)
    uv = cam.project(np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
    assert uv[1, 0] > uv[0, 0] and uv[2, 1] < uv[0, 1]
    with pytest.raises(InputError):
        Camera.look_at([0, 0, 5], [0, 0, 0], [0, 0, 1])


def test_buffers_on_quad():
    cam = front_camera()
    res = render(QUAD_V, QUAD_F, cam)
    assert res.rgb.shape == (64, 64, 3) and res.rgb.dtype == np.uint8
    m = res.mask
    # the quad covers the centre, not the corners
    assert m[32, 32] and not m[0, 0]
    np.testing.assert_allclose(res.depth[m], 5.0, atol=1e-4)
    assert np.isinf(res.depth[~m]).all() and (res.face_id[~m] == -1).all()
    np.testing.assert_allclose(res.normal[m], np.broadcast_to([0.0, 0.0, 1.0], (m.sum(), 3)),
                               atol=1e-6)
    # barycentrics rebuild the hit points, which lie on the camera rays
    tri = QUAD_V[QUAD_F[res.face_id[m]]]
    pts = np.einsum("nk,nkc->nc", res.bary[m], tri)
    v, u = np.nonzero(m)
    np.testing.assert_allclose(cam.project(pts), np.c_[u + 0.5, v + 0.5], atol=1e-3)
    np.testing.assert_allclose(res.bary[m].sum(1), 1.0)
    # a surface facing the light is shaded at full strength
    assert res.rgb[32, 32].max() > 200 and res.rgb[0, 0].max() == 0


def test_back_faces_are_two_sided():
    res = render(QUAD_V, QUAD_F[:, ::-1], front_camera())
    m = res.mask
    np.testing.assert_allclose(res.normal[m][:, 2], 1.0, atol=1e-6)


def test_occlusion_first_hit_wins():
    far = QUAD_V - [0.0, 0.0, 1.0]
    v = np.r_[QUAD_V * 0.5, far]
    f = np.r_[QUAD_F, QUAD_F + 4]
    res = render(v, f, front_camera())
    assert res.face_id[32, 32] in (0, 1)
    assert res.face_id[20, 32] in (2, 3)  # outside the near quad, inside the far one


def test_vertex_colors_and_texture():
    cam = front_camera(32)
    colors = np.array([[255, 0, 0], [255, 0, 0], [255, 0, 0], [255, 0, 0]], np.uint8)
    res = render(QUAD_V, QUAD_F, cam, vertex_colors=colors)
    c = res.rgb[16, 16].astype(int)
    assert c[0] > 200 and c[1] < 10 and c[2] < 10
    tex = np.zeros((2, 2, 3), np.uint8)
    tex[:, :, 1] = 255  # green everywhere
    uv = (QUAD_V[:, :2] + 1) / 2
    res = render(QUAD_V, QUAD_F, cam, uv=uv, texture=tex)
    c = res.rgb[16, 16].astype(int)
    assert c[1] > 200 and c[0] < 10
    # per-corner uv, NaN = untextured face
    corner = uv[QUAD_F].copy()
    corner[1] = np.nan
    res = render(QUAD_V, QUAD_F, cam, uv=corner, texture=tex)
    faces = res.face_id[res.mask]
    colors = res.rgb[res.mask]
    assert (colors[faces == 0][:, 1] > 200).all() and (colors[faces == 1][:, 0] > 150).all()


def test_sample_texture_bilinear():
    tex = np.array([[[0.0, 0, 0], [1.0, 1, 1]]])  # 1 x 2: black | white
    out = sample_texture(tex, np.array([[0.25, 0.5], [0.5, 0.5], [0.75, 0.5]]))
    np.testing.assert_allclose(out[:, 0], [0.0, 0.5, 1.0], atol=1e-9)


def test_frame_mesh_fits_the_mesh():
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(500, 3)) * [3.0, 5.0, 2.0] + [10.0, -4.0, 7.0]
    for up, fwd in (([0, 1, 0], [0, 0, 1]), ([0, 0, 1], [-1, 0, 0])):
        for yaw in (0.0, 35.0, -35.0):
            cam = frame_mesh(pts, np.array(up, float), np.array(fwd, float), yaw_deg=yaw,
                             width=200, height=100)
            uv = cam.project(pts)
            assert (uv >= 0).all() and (uv[:, 0] <= 200).all() and (uv[:, 1] <= 100).all()
            # the mesh fills the image along at least one axis
            span = (uv.max(0) - uv.min(0)) / [200, 100]
            assert span.max() > 0.85
    frame = head_frame(np.array([0, 0, 2.0]), np.array([1.0, 0, 0.3]))
    np.testing.assert_allclose(frame @ frame.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(frame[0], [0, 1, 0], atol=1e-12)  # left = up x forward


def test_yaw_sees_the_subjects_left():
    # a head frame up +Y, forward +Z: the subject's left is +X
    cam = frame_mesh(QUAD_V, np.array([0, 1.0, 0]), np.array([0, 0, 1.0]), yaw_deg=40)
    assert cam.eye[0] > 0


def test_heatmap_colors():
    c = render_heatmap_colors(np.array([0.0, 0.5, 1.0, 2.0, np.nan]), vmax=1.0)
    assert c.shape == (5, 3) and c.dtype == np.uint8
    assert (c[2] == c[3]).all()  # clipped at vmax
    assert c[0, 2] > c[0, 0] and c[2, 0] > c[2, 2]  # blue -> red
    assert (c[4] == 128).all()


def test_bad_inputs():
    with pytest.raises(InputError):
        RayTarget(QUAD_V, np.array([[0, 1, 7]]))
    with pytest.raises(InputError):
        RayTarget(QUAD_V[:, :2], QUAD_F)


def test_speed_100k_faces():
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=6)  # 81,920 faces
    bumpy = sphere.vertices * (1 + 0.05 * np.sin(7 * sphere.vertices[:, :1]))
    v = np.r_[bumpy, bumpy + [2.5, 0, 0]]
    f = np.r_[sphere.faces, sphere.faces + len(bumpy)][:100_000]
    target = RayTarget(v, f)
    cam = frame_mesh(v, np.array([0, 1.0, 0]), np.array([0, 0, 1.0]))
    render(None, None, cam, target=target)
    t = time.perf_counter()
    res = render(None, None, cam, target=target, width=512, height=512)
    dt = time.perf_counter() - t
    print(f"512x512 render of {len(f)} faces: {dt:.3f} s")
    assert res.mask.mean() > 0.1
    assert dt < 2.0  # ~0.1-0.3 s here; loose for a loaded 2-core CI machine


def test_ray_targets_of_one_mesh_share_their_bvh():
    """A second RayTarget of equal contents reuses the first's intersector (the rig casts at
    its neutral head three times); a moved mesh gets its own, and both still hit right."""
    a = RayTarget(QUAD_V.copy(), QUAD_F)
    b = RayTarget(QUAD_V.copy(), QUAD_F.copy())
    moved = RayTarget(QUAD_V + [0.0, 0.0, 1.0], QUAD_F)
    assert b._intersector is a._intersector
    assert moved._intersector is not a._intersector
    o, d = np.array([[0.2, 0.3, 5.0]]), np.array([[0.0, 0.0, -1.0]])
    assert np.allclose(a.intersect(o, d)[2], [[0.2, 0.3, 0.0]])
    assert np.allclose(moved.intersect(o, d)[2], [[0.2, 0.3, 1.0]])


@pytest.mark.parametrize("scale, offset", [(1.0, 0.0), (100.0, 0.0), (0.01, 5.0)])
def test_embree_scene_hits_as_trimesh_does(scale, offset):
    """The direct embreex scene (``render.EmbreeScene``) gives trimesh's embree intersector's
    hits bit for bit (same shift and scale for float32), in m, cm and mm and off the origin,
    on a mesh with unreferenced vertices."""
    import trimesh
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    from toporig_cli.landmarks.render import EmbreeScene

    sphere = trimesh.creation.icosphere(subdivisions=4)
    bumpy = sphere.vertices * (1 + 0.05 * np.sin(7 * sphere.vertices[:, :1]))
    v = np.r_[bumpy, [[9.0, 9.0, 9.0]]] * scale + offset  # the last vertex is in no face
    f = np.asarray(sphere.faces, np.int64)
    rng = np.random.default_rng(0)
    o = (rng.normal(size=(5000, 3)) * 3 * scale + offset).astype(np.float32)
    d = (offset - o) / np.linalg.norm(offset - o, axis=1, keepdims=True)
    d = (d + rng.normal(size=d.shape) * 0.1).astype(np.float32)
    ours = EmbreeScene(v, f).run(o, d, output=1)
    theirs = RayMeshIntersector(trimesh.Trimesh(v, f, process=False, validate=False))._scene.run(
        o, d, output=1)
    assert (np.asarray(ours["primID"]) >= 0).mean() > 0.5
    for key in ("primID", "u", "v", "tfar"):
        assert np.array_equal(np.asarray(ours[key]), np.asarray(theirs[key])), key
