"""Face detection on the heads artists have: one case per detection-suite class, and "no face
found" as one short line with exit code 3.

The cases come from ``benchmarks/detection_cases.py`` (ICT FaceKit identities made eyeless,
dressed, cut, warped, decimated, coloured or placed; the answer is ICT's landmark embedding
carried along), made smaller here (10k faces) so each detection takes about a second. Errors
are mm at a 240 mm head height. The full suite with its figures is
``benchmarks/detection_suite.py``.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from detection_cases import CLASSES, CaseMaker

from toporig_cli.errors import LandmarkError
from toporig_cli.landmarks import detect_landmarks_full

MM = 240.0 / 22.3
IDENTITY = 1001
SMALL_FACES = 10_000
MEDIAN_MM = {"caricature": 6.0, "low-poly caricature turned": 8.0, "decimated": 6.0}
"""Median error bounds against the carried answer; 4 mm elsewhere. MediaPipe keeps human
proportions, so strong warps and coarse meshes sit further from the answer (the suite's
figures: benchmarks/results/detection_suite.md)."""
FRAME_DEG = 15.0


@pytest.fixture(scope="module")
def maker(ict_dir):
    from toporig_cli.data.anchors import ict_landmark_anchors
    from toporig_cli.data.ict import load_ict

    model = load_ict(ict_dir)
    return CaseMaker(model, ict_landmark_anchors(model))


def _small(case):
    """The case decimated to ``SMALL_FACES`` (its answer is a set of points, so it stays)."""
    from toporig_cli.data.remesh import RemeshSpec, remesh

    if len(case.faces) > 2 * SMALL_FACES and not case.shading:
        case.vertices, case.faces = remesh(case.vertices, case.faces,
                                           RemeshSpec("decimate", SMALL_FACES // 2))
    return case


def _angle(a, b) -> float:
    return float(np.degrees(np.arccos(np.clip(np.dot(a, b), -1.0, 1.0))))


def _detect(case):
    det = detect_landmarks_full(case.vertices, case.faces, **case.shading)
    pts = case.to_ict(det.landmarks.points)
    truth = case.to_ict(case.truth)
    ok = np.isfinite(pts).all(1) & np.isfinite(truth).all(1)
    err = np.linalg.norm(pts[ok] - truth[ok], axis=1) * MM
    frame = max(_angle(det.landmarks.up, case.rotation[:, 1]),
                _angle(det.landmarks.forward, case.rotation[:, 2]))
    return det, pts, err, frame


@pytest.fixture(scope="module")
def axis_aligned(maker):
    """The plain head at full size: the twin of the rotated and unit-scaled cases."""
    case = maker.make("axis-aligned", IDENTITY, np.random.default_rng(0))
    return case, _detect(case)


@pytest.mark.parametrize("cls", [c for c in CLASSES if c not in ("axis-aligned", "cartoon")])
def test_suite_class(maker, axis_aligned, cls):
    index = {"rotated": 7, "units": 1}.get(cls, 0)  # 45 deg about Y in mm; metres
    case = maker.make(cls, IDENTITY, np.random.default_rng([IDENTITY, index]), index)
    if cls not in ("rotated", "units"):
        case = _small(case)
    det, pts, err, frame = _detect(case)
    print(f"{case.name}: {len(case.faces)} faces, median {np.median(err):.2f} mm, "
          f"p90 {np.percentile(err, 90):.2f} mm, frame off {frame:.1f} deg, {det.views} views")
    assert det.landmarks.valid.sum() >= 400
    assert frame < FRAME_DEG
    assert np.median(err) < MEDIAN_MM.get(cls, 4.0)
    if cls in ("rotated", "units"):
        # the same head, axis-aligned in cm: the placement must not change the answer
        _, (_, ref, _, _) = axis_aligned
        ok = np.isfinite(pts).all(1) & np.isfinite(ref).all(1)
        agree = np.linalg.norm(pts[ok] - ref[ok], axis=1) * MM
        assert np.median(agree) < 1.0, f"disagrees with the axis-aligned head by {agree}"


def test_axis_aligned(axis_aligned):
    _, (det, _, err, frame) = axis_aligned
    assert frame < 5.0 and np.median(err) < 2.5  # an identity holds its head ~3 deg off ICT
    assert det.views <= 30  # a plain head stays on the fast path: axis views, one refinement


def test_cartoon_finds_or_fails_in_one_line(maker):
    """No human proportions: a detection in the right frame, or one short clear line."""
    case = _small(maker.make("cartoon", IDENTITY, np.random.default_rng(0)))
    try:
        det, _, _, frame = _detect(case)
    except LandmarkError as exc:
        assert "\n" not in str(exc) and len(str(exc)) < 160 and "--landmarks" in str(exc)
    else:
        assert frame < 30.0 and det.landmarks.valid.sum() >= 300


def test_big_eyes_are_detected_in_human_proportions(maker, monkeypatch):
    """``landmarks.eye_scale``: a caricature with eyes 1.5x a person's is detected again with
    its eye regions shrunk, and sits a millimetre nearer the answer (10k faces: 3.63 -> 2.58 mm
    median); its landmarks stay on the input's own surface."""
    import toporig_cli.landmarks.pipeline as pipeline
    from toporig_cli.prior.surface import closest_on_surface

    case = _small(maker.make("caricature", IDENTITY, np.random.default_rng([IDENTITY, 2]), 2))
    det, _, err, _ = _detect(case)
    assert any(line.startswith("eyeballs 1.") for line in det.tried), det.tried
    found = det.landmarks.points[det.landmarks.valid]
    on = closest_on_surface(case.vertices, case.faces, found, k=64)[2]
    assert np.max(on) < 1e-6 * np.ptp(case.vertices)
    monkeypatch.setattr(pipeline, "human_eyed", lambda *args: None)
    _, _, plain, _ = _detect(case)
    print(f"{case.name}: median {np.median(plain):.2f} -> {np.median(err):.2f} mm")
    assert np.median(err) < np.median(plain) - 0.5


# --- no face ------------------------------------------------------------------------------

def _write_obj(path: Path, v: np.ndarray, f: np.ndarray) -> Path:
    path.write_text("".join(f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in v)
                    + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f))
    return path


def _sphere():
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=4, radius=10.0)
    return np.asarray(s.vertices), np.asarray(s.faces)


def _box():
    import trimesh

    b = trimesh.creation.box(extents=(20.0, 25.0, 18.0))
    return np.asarray(b.vertices), np.asarray(b.faces)


@pytest.mark.parametrize("shape", [_sphere, _box], ids=["sphere", "box"])
def test_no_face_is_one_line_exit_3(tmp_path, shape):
    _write_obj(tmp_path / "thing.obj", *shape())
    exe = shutil.which("toporig") or str(Path(sys.executable).parent / "toporig")
    proc = subprocess.run([exe, "landmarks", "thing.obj", "-o", "lm.json", "--preview",
                           "lm.png"], check=False, cwd=tmp_path, capture_output=True, text=True,
                          timeout=300, env={**os.environ, "COLUMNS": "80"})
    assert proc.returncode == 3, proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    line = lines[0]
    print(line)
    assert len(line) < 160
    assert line.startswith("error: no face found (tried ") and "--up/--forward" in line
    assert "--landmarks FILE" in line and "lm.json" in line
    # the details went to the search log, not the line
    report = json.loads((tmp_path / "lm.json").read_text())
    assert report["format"] == "toporig-landmarks-search/1" and "points" not in report
    assert report["views"] >= 24 and len(report["search"]) >= 24
    assert (tmp_path / "lm.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # --verbose logs every view tried on stderr
    proc = subprocess.run([exe, "landmarks", "thing.obj", "-o", "lm2.json", "-v"], check=False,
                          cwd=tmp_path,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 3
    assert proc.stderr.count("landmark search:") >= 24


@pytest.mark.parametrize("cls", ["axis-aligned", "decimated"])
def test_refined_landmarks_sit_closer_to_the_answer(maker, axis_aligned, cls):
    """``prior.refine``: the landmarks read off the template fitted onto the head beat the
    detector's on a plain and on a decimated head; the irises stay as detected; every moved
    landmark lies on the head's surface."""
    from toporig_cli.landmarks.detect import LEFT_EYE_RING, RIGHT_EYE_RING
    from toporig_cli.prior.refine import DETECTED, refine_points
    from toporig_cli.prior.surface import closest_on_surface

    if cls == "axis-aligned":
        case, (det, _, err, _) = axis_aligned
    else:
        case = maker.make(cls, IDENTITY, np.random.default_rng([IDENTITY, 0]), 0)
        det, _, err, _ = _detect(case)
    points, moved, face, bary = refine_points(case.vertices, case.faces, det.landmarks.points)
    truth = case.to_ict(case.truth)
    ok = np.isfinite(points).all(1) & np.isfinite(truth).all(1)
    after = np.linalg.norm(case.to_ict(points)[ok] - truth[ok], axis=1) * MM
    print(f"{case.name}: median {np.median(err):.2f} -> {np.median(after):.2f} mm")
    assert np.median(after) < np.median(err) - 0.15
    np.testing.assert_array_equal(points[DETECTED], det.landmarks.points[DETECTED])
    assert not moved[DETECTED].any() and moved.sum() >= 440
    assert moved[LEFT_EYE_RING].all() and moved[RIGHT_EYE_RING].all()
    # k: a decimated head's long triangles can be far down the centroid order
    on = closest_on_surface(case.vertices, case.faces, points[moved], k=64)[2]
    assert np.max(on) < 1e-6 * np.ptp(case.vertices)
    np.testing.assert_allclose(
        np.einsum("mj,mjc->mc", bary, case.vertices[case.faces[face]]), points[moved])


def test_each_refinement_round_starts_from_the_one_before(axis_aligned):
    """``refine_points(steps=(a, b))`` is round ``b`` run on the landmarks round ``a`` gave (but
    for the lip contours, which go halfway to the detector's own in every round), and the
    default rounds sit closer to the answer than a single one."""
    from toporig_cli.prior.refine import LIP_CONTOURS, REFINE_STEPS, refine_points

    case, (det, _, _, _) = axis_aligned
    v, f, detected = case.vertices, case.faces, det.landmarks.points
    once = refine_points(v, f, detected, steps=(1.5,))[0]
    twice = refine_points(v, f, detected, steps=(1.5, 1.0))[0]
    again = refine_points(v, f, once, steps=(1.0,))[0]
    lips = np.isin(np.arange(len(detected)), LIP_CONTOURS)
    np.testing.assert_allclose(twice[~lips], again[~lips], atol=1e-9)
    assert np.isfinite(twice[lips]).all() and not np.allclose(twice[lips], again[lips])
    truth = case.to_ict(case.truth)
    ok = np.isfinite(once).all(1) & np.isfinite(truth).all(1)

    def median_mm(points):
        return np.median(np.linalg.norm(case.to_ict(points)[ok] - truth[ok], axis=1)) * MM

    single = refine_points(v, f, detected, steps=(1.0,))[0]
    default = refine_points(v, f, detected)[0]
    print(f"1 round {median_mm(single):.2f} mm, {len(REFINE_STEPS)} rounds "
          f"{median_mm(default):.2f}")
    assert len(REFINE_STEPS) > 1 and median_mm(default) < median_mm(single) - 0.03
