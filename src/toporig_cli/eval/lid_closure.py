"""How far each blink shuts its eye, by geometry rather than the classifier: the share of the
eye that a front view of it sees at neutral and still sees with the blink at full weight.

The view is ``VIEW_PX`` square, framed on the eye's landmark loop with ``VIEW_MARGIN`` (as
``tests/test_blinks.py`` counts); a pixel shows the eye when its ray's first hit is one of the
eye's triangles (``rig.eyes.find_eyes``). 0 is a shut eye; a strip left open at a corner reads a
few per cent.

Dimension letters: V welded vertices, F triangles, N rays.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from toporig_cli.controls import BLINKS, to_ict_name

VIEW_PX = 256
VIEW_MARGIN = 1.6
MIN_SEEN = 0.005
"""An eye is measured only when its neutral front view shows it on at least this share of the
pixels (an eye seen through a gap, or a hidden inner layer taken for the eye, is not: on a
caricature mis-found that way, 4-45 px read "0% open" while the lids stayed open)."""


def eye_rays(vertices: np.ndarray, landmarks, eye) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) origins and unit directions of the front view of ``eye``: every pixel centre of a
    ``VIEW_PX`` image framed on its landmark loop (``rig.cavity.EYE_LOOPS``)."""
    from toporig_cli.landmarks.camera import frame_mesh
    from toporig_cli.rig.cavity import EYE_LOOPS

    loop = landmarks.points[list(EYE_LOOPS[0 if eye.suffix == "_R" else 1])]
    cam = frame_mesh(vertices, landmarks.up, landmarks.forward, 0.0, width=VIEW_PX,
                     height=VIEW_PX, margin=VIEW_MARGIN, focus=loop[np.isfinite(loop).all(1)])
    px = np.stack(np.meshgrid(np.arange(VIEW_PX) + 0.5, np.arange(VIEW_PX) + 0.5), -1)
    return cam.pixel_rays(px.reshape(-1, 2))


def first_hits(vertices: np.ndarray, faces: np.ndarray, eye, delta: np.ndarray, weight: float,
               origins: np.ndarray, dirs: np.ndarray):
    """The mesh moved by ``weight`` x ``delta`` (V, 3) and the rays' first hits on it: (moved
    vertices (V, 3), (F,) bool which faces are the eye's, (N,) face hit or -1, (N, 3) hits)."""
    from toporig_cli.landmarks.render import RayTarget

    moved = vertices + weight * delta
    is_eye = np.zeros(len(vertices), bool)
    is_eye[eye.vertices] = True
    face, _, hit = RayTarget(moved, faces).intersect(origins, dirs)
    return moved, is_eye[faces].all(1), face, hit


def eye_pixels(vertices: np.ndarray, faces: np.ndarray, eye, delta: np.ndarray, weight: float,
               origins: np.ndarray, dirs: np.ndarray) -> int:
    """How many of the rays first hit the eye with ``delta`` applied at ``weight``."""
    _, eye_face, face, _ = first_hits(vertices, faces, eye, delta, weight, origins, dirs)
    return int(eye_face[face[face >= 0]].sum())


def blinks_left_open(mesh, landmarks, names: Sequence[str], deltas: np.ndarray
                     ) -> dict[str, float]:
    """{blink target name: share of its eye still seen at full weight} for the targets among
    ``names`` (ICT or ARKit) that are blinks, with (K, V, 3) ``deltas`` on the welded ``mesh``;
    {} when the eyes cannot be found (an eyeless sculpt); an eye the view barely sees
    (``MIN_SEEN``) is left out."""
    from toporig_cli.errors import LandmarkError
    from toporig_cli.rig.eyes import find_eyes

    wanted = {n: to_ict_name(n) for n in names if to_ict_name(n) in BLINKS}
    if not wanted:
        return {}
    try:
        eyes = {e.suffix: e for e in find_eyes(mesh, landmarks)}
    except LandmarkError:
        return {}
    v, f = mesh.vertices, mesh.faces
    out = {}
    for name, ict in wanted.items():
        eye = eyes.get(ict[-2:])
        if eye is None:
            continue
        origins, dirs = eye_rays(v, landmarks, eye)
        delta = deltas[list(names).index(name)]
        seen = eye_pixels(v, f, eye, delta, 0.0, origins, dirs)
        if seen >= MIN_SEEN * len(origins):
            out[name] = eye_pixels(v, f, eye, delta, 1.0, origins, dirs) / seen
    return out
