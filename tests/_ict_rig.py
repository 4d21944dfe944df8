"""ICT fixtures for the rig geometry tests: the neutral head welded, and landmarks placed on it.

The landmark set is synthetic: MediaPipe indices the rig modules use are put on ICT vertices
(ICT's 68 Multi-PIE landmark vertices, and the cornea apex for the irises), so these tests do not
depend on the detector. ICT ranges (README): teeth 17039-21450 (upper 17039-19246, lower
19247-21450), eyeballs 21451-24590.
"""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

import numpy as np

from toporig_cli.core.asset import Asset, Primitive
from toporig_cli.core.weld import WeldedMesh, weld
from toporig_cli.landmarks.schema import NUM_LANDMARKS, LandmarkSet

UPPER_TEETH = np.arange(17039, 19247)
LOWER_TEETH = np.arange(19247, 21451)
# subject's left (+X) eye: sclera shell 21451-22220, inner sphere 22221-23020
EYEBALL_POS_X = np.arange(21451, 23021)
EYEBALL_NEG_X = np.arange(23021, 24591)

# MediaPipe index -> ICT 68-landmark index
MP_FROM_68 = {
    33: 36, 133: 39, 159: 37, 145: 41, 362: 42, 263: 45, 386: 44, 374: 46, 1: 30,
    61: 48, 291: 54, 0: 51, 17: 57, 78: 60, 308: 64, 13: 62, 14: 66,
    87: 67, 317: 65, 84: 58, 314: 56, 152: 8, 148: 7, 377: 9,
    58: 4, 288: 12, 172: 5, 397: 11, 132: 2, 361: 14,
    4: 30, 6: 27, 168: 27, 197: 28, 195: 29,
}


def _read_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    verts, tris = [], []
    for line in path.read_text().splitlines():
        if line.startswith("v "):
            verts.append(line.split()[1:4])
        elif line.startswith("f "):
            idx = [int(t.split("/")[0]) - 1 for t in line.split()[1:]]
            tris.extend((idx[0], idx[i], idx[i + 1]) for i in range(1, len(idx) - 1))
    return np.asarray(verts, float), np.asarray(tris, np.int64)


def _read_v(path: Path) -> np.ndarray:
    rows = [line.split()[1:4] for line in path.read_text().splitlines() if line.startswith("v ")]
    return np.asarray(rows, float)


@lru_cache(maxsize=2)
def ict_neutral(ict_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """(26719, 3) neutral vertices (cm) and (F, 3) fan-triangulated faces."""
    return _read_obj(Path(ict_dir) / "generic_neutral_mesh.obj")


@lru_cache(maxsize=4)
def ict_delta(ict_dir: Path, name: str) -> np.ndarray:
    """(26719, 3) expression delta."""
    return _read_v(Path(ict_dir) / f"{name}.obj") - ict_neutral(ict_dir)[0]


def ict_landmark68(ict_dir: Path) -> np.ndarray:
    return np.asarray(json.loads((Path(ict_dir) / "vertex_indices.json").read_text())
                      ["idx_to_landmark_verts"], np.int64)


@lru_cache(maxsize=2)
def ict_welded(ict_dir: Path) -> WeldedMesh:
    v, f = ict_neutral(ict_dir)
    asset = Asset(path=Path("ict.obj"), format="obj",
                  primitives=[Primitive(positions=v, triangles=f)])
    return weld(asset)


def ict_landmarks(ict_dir: Path, mesh: WeldedMesh) -> LandmarkSet:
    """A LandmarkSet on the welded ICT head (points on vertices, anchors one-hot)."""
    v, _ = ict_neutral(ict_dir)
    lm68 = ict_landmark68(ict_dir)
    source = {mp: int(lm68[k]) for mp, k in MP_FROM_68.items()}
    # irises: the cornea apex (frontmost sclera-shell vertex) of each eye
    source[473] = int(EYEBALL_POS_X[np.argmax(v[EYEBALL_POS_X, 2])])
    source[468] = int(EYEBALL_NEG_X[np.argmax(v[EYEBALL_NEG_X, 2])])
    welded_of = mesh.corner_maps[0]
    # one face per welded vertex, with the vertex's corner slot
    face_of = np.full(len(mesh.vertices), -1)
    slot_of = np.zeros(len(mesh.vertices), np.int64)
    for k in range(3):
        face_of[mesh.faces[:, k]] = np.arange(len(mesh.faces))
        slot_of[mesh.faces[:, k]] = k
    points = np.full((NUM_LANDMARKS, 3), np.nan)
    face = np.full(NUM_LANDMARKS, -1, np.int64)
    bary = np.zeros((NUM_LANDMARKS, 3))
    for mp, vid in source.items():
        w = welded_of[vid]
        points[mp] = mesh.vertices[w]
        face[mp] = face_of[w]
        slot = slot_of[w]
        bary[mp, slot] = 1.0
    return LandmarkSet(points=points, face=face, bary=bary,
                       confidence=np.isfinite(points).all(1).astype(float),
                       up=np.array([0.0, 1.0, 0.0]), forward=np.array([0.0, 0.0, 1.0]),
                       head_height=float(np.ptp(v[:, 1])))


def random_rotation(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


@lru_cache(maxsize=1)
def ict_detected_landmarks(ict_dir: Path) -> LandmarkSet:
    """The real detector's landmarks on the welded ICT head (~4 s, cached per session)."""
    from toporig_cli.landmarks.pipeline import detect_landmarks

    mesh = ict_welded(ict_dir)
    return detect_landmarks(mesh.vertices, mesh.faces, up=np.array([0.0, 1.0, 0.0]),
                            forward=np.array([0.0, 0.0, 1.0]))
