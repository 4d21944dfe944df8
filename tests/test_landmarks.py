"""Landmark pipeline on ICT FaceKit heads: orientation invariance, units, remeshing, failures.

Errors are reported in mm at a 240 mm head height: ICT is in centimetres and its chin-to-crown
height is 22.3 cm, so 1 ICT unit = 240 / 22.3 mm.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from toporig_cli.errors import LandmarkError
from toporig_cli.landmarks import (detect_blendshapes, detect_landmarks, detect_landmarks_full,
                                   evaluate_anchors, load_landmarks_file, template_landmarks)
from toporig_cli.landmarks.fit import similarity_fit

MM = 240.0 / 22.3
"""mm per ICT unit at a 240 mm head height."""
UP, FWD = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
# Landmarks on depth discontinuities (inner lip seam, eyelid margins, nostrils) can jump
# between surfaces, so agreement is judged on the median and 90th percentile.
AXIS_MEDIAN_MM, AXIS_P90_MM = 1.0, 3.0
TILT_MEDIAN_MM, TILT_P90_MM = 1.5, 4.0


def read_obj(path: Path, faces: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """Vertices (V, 3) in file order and fan-triangulated faces (F, 3) of an OBJ."""
    data = path.read_bytes()
    verts = np.array(re.findall(rb"^v\s+(\S+)\s+(\S+)\s+(\S+)", data, re.M), np.float64)
    if not faces:
        return verts, None
    tris = []
    for line in re.findall(rb"^f\s+(.+)$", data, re.M):
        idx = [int(t.split(b"/")[0]) for t in line.split()]
        tris.extend((idx[0], idx[k], idx[k + 1]) for k in range(1, len(idx) - 1))
    return verts, np.array(tris, np.int64) - 1


def errors_mm(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    both = np.isfinite(a).all(1) & np.isfinite(b).all(1)
    return np.linalg.norm(a[both] - b[both], axis=1) * MM


def decimate(v: np.ndarray, f: np.ndarray, target: int) -> tuple[np.ndarray, np.ndarray]:
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(v, f))
    ms.meshing_decimation_quadric_edge_collapse(targetfacenum=target, preservenormal=True)
    m = ms.current_mesh()
    return m.vertex_matrix().astype(np.float64), m.face_matrix().astype(np.int64)


@pytest.fixture(scope="module")
def neutral(ict_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    return read_obj(ict_dir / "generic_neutral_mesh.obj")


@pytest.fixture(scope="module")
def small_head(neutral) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A 12k-face decimated neutral and its landmarks at the known frame."""
    v, f = decimate(*neutral, 12000)
    return v, f, detect_landmarks(v, f, up=UP, forward=FWD).points


def test_neutral_known_orientation(neutral):
    v, f = neutral
    det = detect_landmarks_full(v, f, up=UP, forward=FWD)
    lm = det.landmarks
    assert lm.valid.sum() >= 470
    assert lm.head_height == pytest.approx(v[:, 1].max() - v[:, 1].min())
    # anchors reproduce the points, and lie on the given faces
    np.testing.assert_allclose(evaluate_anchors(v, f, lm.face, lm.bary)[lm.valid],
                               lm.points[lm.valid], atol=1e-9)
    assert ((lm.bary >= 0) & (lm.bary <= 1)).all()
    # the face is where it should be: nose tip (1) in front, chin (152) below the eyes
    assert lm.points[1, 2] > lm.points[33, 2] and lm.points[152, 1] < lm.points[33, 1]
    # subject's left eye corner (263) is on +X
    assert lm.points[263, 0] > 0 > lm.points[33, 0]
    # the lifted points fit the canonical template well
    ok = lm.valid[:468]
    s, rot, t = similarity_fit(template_landmarks()[:468][ok], lm.points[:468][ok])
    fitted = s * template_landmarks()[:468][ok] @ rot.T + t
    assert np.median(np.linalg.norm(fitted - lm.points[:468][ok], axis=1)) * MM < 5.0


def test_random_identities(ict_dir, neutral):
    v0, f = neutral
    modes = np.stack([read_obj(ict_dir / f"identity{k:03d}.obj", faces=False)[0] - v0
                      for k in range(20)])  # the 20 largest PCA modes
    rng = np.random.default_rng(7)
    for _ in range(2):
        v = v0 + np.einsum("k,kvc->vc", rng.standard_normal(len(modes)), modes)
        lm = detect_landmarks(v, f)  # orientation searched too
        assert lm.valid.sum() >= 460
        assert abs(lm.up @ UP) > 0.98 and abs(lm.forward @ FWD) > 0.98


def _all_rotations() -> np.ndarray:
    return Rotation.create_group("O").as_matrix()


def test_24_axis_aligned_rotations(small_head):
    v, f, ref = small_head
    med, p90 = [], []
    for rot in _all_rotations():
        lm = detect_landmarks(v @ rot.T, f)
        err = errors_mm(lm.points @ rot, ref)
        assert len(err) >= 460
        med.append(np.median(err))
        p90.append(np.percentile(err, 90))
    print(f"24 rotations: median {np.median(med):.2f} mm (worst {max(med):.2f}), "
          f"p90 worst {max(p90):.2f} mm")
    assert max(med) < AXIS_MEDIAN_MM and max(p90) < AXIS_P90_MM


def test_conventional_frames_are_searched_first(small_head):
    """A head facing +Z with +Y up (glTF, OBJ) and one facing -Y with +Z up (Blender) are found
    in their first axis view, upright: the search tries the conventions first."""
    v, f, _ = small_head
    z_up = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # +Y -> +Z, +Z -> -Y
    for verts, up, fwd in ((v, UP, FWD), (v @ z_up.T, [0.0, 0.0, 1.0], [0.0, -1.0, 0.0])):
        det = detect_landmarks_full(verts, f)
        first = next(i for i, line in enumerate(det.tried) if ": fit" in line)
        # +Z first (upright, roll 0); a Z-up head after the 4 rolls of the view from above
        assert det.tried[first] == det.tried[0 if fwd[2] else 4]
        assert det.tried[first].startswith(f"forward {'+Z' if fwd[2] else '-Y'} at 256 px: fit")
        assert det.views <= 14  # the old axis order took 24 or more for +Z
        assert np.allclose(det.landmarks.up, up) and np.allclose(det.landmarks.forward, fwd)


def test_random_tilts(small_head):
    v, f, ref = small_head
    rng = np.random.default_rng(3)
    for _ in range(3):
        rot = Rotation.from_euler("xyz", rng.uniform(-30, 30, 3), degrees=True).as_matrix()
        lm = detect_landmarks(v @ rot.T, f)
        err = errors_mm(lm.points @ rot, ref)
        print(f"tilt: median {np.median(err):.2f} mm, p90 {np.percentile(err, 90):.2f} mm")
        assert np.median(err) < TILT_MEDIAN_MM and np.percentile(err, 90) < TILT_P90_MM


def test_up_only_override(small_head):
    v, f, ref = small_head
    rot = Rotation.from_euler("zx", [90, 90], degrees=True).as_matrix()
    lm = detect_landmarks(v @ rot.T, f, up=rot @ UP)  # forward searched around the given up
    np.testing.assert_allclose(lm.up, rot @ UP, atol=1e-9)
    assert np.median(errors_mm(lm.points @ rot, ref)) < AXIS_MEDIAN_MM


def test_units_agree(small_head):
    v, f, ref = small_head
    for scale in (10.0, 0.01):  # mm, m
        lm = detect_landmarks(v * scale, f, up=UP if scale > 1 else None,
                              forward=FWD if scale > 1 else None)
        assert lm.head_height == pytest.approx((v[:, 1].max() - v[:, 1].min()) * scale)
        err = errors_mm(lm.points / scale, ref)
        assert np.median(err) < AXIS_MEDIAN_MM and np.percentile(err, 90) < AXIS_P90_MM


def test_remeshed_copy_agrees(small_head):
    import pymeshlab

    v, f, ref = small_head
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(v, f))
    ms.meshing_isotropic_explicit_remeshing(iterations=2,
                                            targetlen=pymeshlab.PercentageValue(0.8))
    m = ms.current_mesh()
    rv, rf = m.vertex_matrix().astype(np.float64), m.face_matrix().astype(np.int64)
    assert len(rf) != len(f)
    lm = detect_landmarks(rv, rf, up=UP, forward=FWD)
    err = errors_mm(lm.points, ref)
    print(f"remeshed ({len(rf)} faces): median {np.median(err):.2f} mm, "
          f"p90 {np.percentile(err, 90):.2f} mm")
    assert np.median(err) < 1.5 and np.percentile(err, 90) < 4.0


def test_occluder_is_not_landed_on(small_head):
    """A strip hovering 2.5 cm in front of the brow: landmarks behind it are taken from a side
    view or flagged, never placed on the strip."""
    import trimesh

    v, f, ref = small_head
    strip = trimesh.creation.box(extents=(5.0, 1.2, 0.3))
    strip.apply_translation([3.0, 4.6, 14.5])
    vv = np.r_[v, strip.vertices]
    ff = np.r_[f, np.asarray(strip.faces) + len(v)]
    lm = detect_landmarks(vv, ff, up=UP, forward=FWD)
    assert not (lm.face >= len(f)).any()
    assert lm.valid.sum() >= 440
    # Landmarks behind the strip come from the side views, which are less precise: measured
    # 0.46-1.0 mm median (it varies with MediaPipe's run-to-run noise), so a 1.5 mm bound.
    assert np.median(errors_mm(lm.points, ref)) < 1.5


def test_small_face_on_a_body(small_head):
    """A head on a large box "torso", lying on its side: the face is too small for the whole-view
    search, so the top-centre crops find it."""
    import trimesh

    v, f, ref = small_head
    torso = trimesh.creation.box(extents=(60.0, 80.0, 30.0))
    torso.apply_translation([0.0, -60.0, 0.0])
    vv = np.r_[v, torso.vertices]
    ff = np.r_[f, np.asarray(torso.faces) + len(v)]
    rot = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    lm = detect_landmarks(vv @ rot.T, ff)
    np.testing.assert_allclose(lm.up, rot @ UP, atol=0.05)
    assert np.median(errors_mm(lm.points @ rot, ref)) < TILT_MEDIAN_MM


def _sphere() -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=4, radius=10.0)
    return np.asarray(s.vertices), np.asarray(s.faces)


def _box() -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    b = trimesh.creation.box(extents=(20.0, 25.0, 18.0))
    return np.asarray(b.vertices), np.asarray(b.faces)


@pytest.mark.parametrize("shape", [_sphere, _box], ids=["sphere", "box"])
def test_non_heads_fail_cleanly(shape):
    v, f = shape()
    with pytest.raises(LandmarkError, match="--up/--forward") as info:
        detect_landmarks(v, f)
    assert "tried" in str(info.value) and "--landmarks" in str(info.value)
    print(info.value)


def test_bad_frame_is_rejected(neutral):
    v, f = neutral
    with pytest.raises(LandmarkError):
        detect_landmarks(v, f, up=UP, forward=UP)


def test_blendshapes_on_render(neutral):
    det = detect_landmarks_full(*neutral, up=UP, forward=FWD)
    scores = detect_blendshapes(det.front.rgb)
    assert scores is not None and len(scores) == 52 and "_neutral" in scores
    assert all(0.0 <= s <= 1.0 for s in scores.values())
    assert "jawOpen" in scores and scores["jawOpen"] < 0.5


def test_cli_end_to_end(tmp_path, small_head):
    from typer.testing import CliRunner

    from toporig_cli.cli.app import app

    v, f, ref = small_head
    head = tmp_path / "head.obj"
    head.write_text("".join(f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in v)
                    + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f))
    out, png = tmp_path / "lm.json", tmp_path / "lm.png"
    args = ["landmarks", str(head), "-o", str(out), "--preview", str(png), "--up", "+Y",
            "--forward", "+z"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    obj = json.loads(out.read_text())
    assert obj["format"] == "toporig-landmarks/1"
    assert set(obj) == {"format", "points", "face", "bary", "confidence", "up", "forward",
                        "head_height"}
    assert len(obj["points"]) == 478 and obj["up"] == [0.0, 1.0, 0.0]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    points, _ = load_landmarks_file(out)
    # what every command uses: the detection, refined by the fitted template (prior.refine)
    from toporig_cli.prior.refine import DETECTED, refine_points

    assert np.median(errors_mm(points, refine_points(v, f, ref)[0])) < 0.5
    assert np.median(errors_mm(points[DETECTED], ref[DETECTED])) < 0.5
    # refuses to overwrite without --force
    assert CliRunner().invoke(app, args).exit_code != 0


def test_asset_shading_texture_and_colors():
    import cv2

    from toporig_cli.core.asset import Asset, Material, Primitive
    from toporig_cli.core.weld import weld
    from toporig_cli.landmarks import Camera, render
    from toporig_cli.landmarks.pipeline import asset_shading

    quad = np.array([[-1.0, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]])
    tris = np.array([[0, 1, 2], [0, 2, 3]])
    tex = np.zeros((4, 4, 3), np.uint8)
    tex[:, :, 2] = 255  # BGR red
    png = cv2.imencode(".png", tex)[1].tobytes()
    left = Primitive(positions=quad * 0.5 - [1.0, 0, 0], triangles=tris,
                     colors=np.tile([0.0, 1.0, 0.0, 1.0], (4, 1)))
    right = Primitive(positions=quad * 0.5 + [1.0, 0, 0], triangles=tris, material=0,
                      uv=(quad[:, :2] + 1) / 2)
    asset = Asset(path=Path("x.glb"), format="glb", primitives=[left, right],
                  materials=[Material(name="skin", texture=png, texture_mime="image/png")])
    welded = weld(asset)
    shading = asset_shading(asset, welded)
    assert shading["uv"].shape == (len(welded.faces), 3, 2)
    assert shading["vertex_colors"].shape == (len(welded.vertices), 4)
    cam = Camera.look_at([0, 0, 8.0], [0, 0, 0], [0, 1.0, 0], width=64, height=64)
    rgb = render(welded.vertices, welded.faces, cam, **shading).rgb.astype(int)
    assert rgb[32, 9, 1] > 200 and rgb[32, 9, 0] < 10  # left: green vertex colour
    assert rgb[32, 55, 0] > 200 and rgb[32, 55, 1] < 10  # right: red texture


def test_mediapipe_loads_without_its_drawing_helpers():
    """``import_mediapipe`` leaves MediaPipe's drawing modules (and through them
    matplotlib.pyplot, 1.6 s) unloaded until read; the detector still works without them."""
    import subprocess
    import sys

    code = ("import sys; from toporig_cli.landmarks.detect import import_mediapipe, shared_detector;"
            "import numpy as np; import_mediapipe(); shared_detector().detect(np.zeros((64, 64, 3), np.uint8));"
            "print('matplotlib.pyplot' in sys.modules);"
            "from mediapipe.tasks.python import vision; vision.drawing_utils.DrawingSpec;"
            "print('matplotlib.pyplot' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "True"]
