"""``landmarks.eye_scale`` on small generated heads: a skin sphere with two eyeball spheres in
front of it, eye rings drawn around them, eyes of a person's size or of a caricature's."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from toporig_cli.core.geometry import fit_sphere
from toporig_cli.landmarks.detect import LEFT_EYE_RING, RIGHT_EYE_RING
from toporig_cli.landmarks.eye_scale import (BIG_EYES, HUMAN_EYES, SPHERE_RMS, Eyeballs,
                                             find_eyeballs, human_eyed, shrink_eyes)

CENTERS = np.array([[-3.2, 0.0, 0.0], [3.2, 0.0, 0.0]])  # right eye first, cm
SKIN_VERTICES = BALL_VERTICES = 642  # icospheres of 3 subdivisions


def _head(radius: float, *, lash_caps: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertices, faces, landmarks): a 10 cm skin sphere behind two eyeballs of ``radius`` (or,
    with ``lash_caps``, two thin spherical caps where the eyeballs would be), and each eye ring
    a circle of 0.9 ``radius`` in front of its eye; every other landmark is missing."""
    parts = [trimesh.creation.icosphere(subdivisions=3, radius=10.0)]
    parts[0].apply_translation([0.0, 0.0, -10.0 + radius])
    for center in CENTERS:
        ball = trimesh.creation.icosphere(subdivisions=3, radius=radius)
        if lash_caps:
            keep = ball.vertices[:, 2] > 0.85 * radius
            ball.update_faces(keep[ball.faces].all(1))
            ball.remove_unreferenced_vertices()
        ball.apply_translation(center)
        parts.append(ball)
    mesh = trimesh.util.concatenate(parts)
    points = np.full((478, 3), np.nan)
    for ring, center in zip((RIGHT_EYE_RING, LEFT_EYE_RING), CENTERS):
        t = np.linspace(0.0, 2.0 * np.pi, len(ring), endpoint=False)
        points[ring] = center + 0.9 * radius * np.stack(
            [np.cos(t), 0.5 * np.sin(t), np.full_like(t, 0.5)], axis=1)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces), points


@pytest.mark.parametrize("ratio", [0.25, 0.4])
def test_find_eyeballs_recovers_both_spheres(ratio):
    radius = ratio * 6.4
    verts, faces, points = _head(radius)
    eyes = find_eyeballs(verts, faces, points)
    assert eyes is not None
    np.testing.assert_allclose(eyes.centers, CENTERS, atol=1e-6)
    np.testing.assert_allclose(eyes.radii, radius, rtol=1e-6)
    assert eyes.ratio == pytest.approx(ratio, rel=1e-6)


def test_lash_caps_and_missing_eyes_are_not_eyeballs():
    """A cap lies on a sphere but is thin; the skin is a sphere but far too large."""
    verts, faces, points = _head(2.6, lash_caps=True)
    assert find_eyeballs(verts, faces, points) is None
    skin = faces[:, 0] < SKIN_VERTICES
    assert find_eyeballs(verts, faces[skin], points) is None


def test_human_eyes_are_left_alone():
    verts, faces, points = _head(0.25 * 6.4)
    assert 0.25 <= BIG_EYES
    assert human_eyed(verts, faces, points) is None


def test_big_eyes_shrink_to_human_size_and_far_skin_stays():
    verts, faces, points = _head(0.42 * 6.4)
    shrunk, eyes = human_eyed(verts, faces, points)
    assert eyes.ratio == pytest.approx(0.42, rel=1e-6)
    assert shrunk.shape == verts.shape
    for side in range(2):
        _, r, rms = fit_sphere(shrunk[SKIN_VERTICES * (side + 1) + np.arange(BALL_VERTICES)])
        # the other eye's bell bends this one a little (4% of its radius at this ratio)
        assert rms < SPHERE_RMS * r
        assert r / 6.4 == pytest.approx(HUMAN_EYES, rel=0.05)
    far = np.linalg.norm(verts[:, None] - eyes.centers, axis=2).min(1) > 5.0 * eyes.radii.max()
    assert far.any()
    np.testing.assert_allclose(shrunk[far], verts[far], atol=1e-3 * eyes.radii.max())


@pytest.mark.parametrize("ratio", [0.42, 0.7])
def test_shrink_never_folds_space(ratio):
    """The Jacobian of the map stays positive on a grid around both eyes, so no surface can
    fold; at 0.7 the bell's depth is clipped."""
    eyes = Eyeballs(CENTERS, np.full(2, ratio * 6.4))
    h = 1e-4
    axes = [np.linspace(-9.0, 9.0, 37), np.linspace(-5.0, 5.0, 21), np.linspace(-5.0, 5.0, 21)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    jac = np.stack([(shrink_eyes(grid + h * e, eyes) - shrink_eyes(grid - h * e, eyes)) / (2 * h)
                    for e in np.eye(3)], axis=2)
    assert np.linalg.det(jac).min() > 0.0
