"""Read a data directory written by ``toporig data build`` (format ``toporig-data/1``), and
write and check its sample files.

K = 45 learned controls (``controls.LEARNED``), V vertices, F triangles, L = 478 landmarks.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from toporig_cli.controls import LEARNED
from toporig_cli.errors import DataError
from toporig_cli.landmarks.schema import NUM_LANDMARKS

FORMAT = "toporig-data/1"
SAMPLE_KEYS = ("vertices", "faces", "deltas", "control_mask", "landmarks", "landmark_face",
               "landmark_bary", "up", "forward", "head_height", "eye_mask")
"""The arrays of a sample file."""


@dataclass
class Sample:
    """One training mesh.

    Attributes:
        id, identity, stream ("ict" | "transfer"), targets ("ict" | "exact" | "transfer": how
        the targets were made).
        vertices: (V, 3) float32 neutral in the sample's own units and pose.
        faces: (F, 3) int32 triangles.
        deltas: (K, V, 3) float16 displacement per learned control (same units and frame).
        control_mask: (K,) bool, False for controls not supervised in this sample.
        landmarks: (L, 3) float32, NaN where missing; landmark_face (L,) int32 (-1 missing);
        landmark_bary: (L, 3) float32.
        up, forward: (3,) float32 head frame; head_height: extent along ``up`` (sample units),
        so ``240 / head_height`` converts to millimetres at a 240 mm head.
        eye_mask: (V,) bool eyeball vertices.
    """

    id: str
    identity: int
    stream: str
    targets: str
    vertices: np.ndarray
    faces: np.ndarray
    deltas: np.ndarray
    control_mask: np.ndarray
    landmarks: np.ndarray
    landmark_face: np.ndarray
    landmark_bary: np.ndarray
    up: np.ndarray
    forward: np.ndarray
    head_height: float
    eye_mask: np.ndarray

    @property
    def mm_scale(self) -> float:
        """Multiply sample lengths by this to get mm at a 240 mm head height."""
        return 240.0 / float(self.head_height)


class DataDir:
    """A built data directory: manifest, splits, lazily loaded samples.

    ``control_mask`` of samples whose targets were transferred (``targets == "transfer"``) is also
    ANDed with the manifest's ``stream2_dropped`` (so a list decided after the build still
    applies); remeshed samples with exactly carried targets (``targets == "exact"``) keep all.
    """

    def __init__(self, root: str | Path):
        self.root = Path(root)
        path = self.root / "manifest.json"
        try:
            self.manifest = json.loads(path.read_text())
        except FileNotFoundError:
            raise DataError(f"{path}: no manifest (run `toporig data build` first)") from None
        except (OSError, json.JSONDecodeError) as exc:
            raise DataError(f"{path}: unreadable manifest ({exc})") from None
        if self.manifest.get("format") != FORMAT:
            raise DataError(f"{path}: format {self.manifest.get('format')!r}, expected {FORMAT}")
        if tuple(self.manifest["controls"]) != LEARNED:
            raise DataError(f"{path}: control list differs from controls.LEARNED")
        self.controls: tuple[str, ...] = tuple(self.manifest["controls"])
        self.stream2_dropped: tuple[str, ...] = tuple(self.manifest.get("stream2_dropped", ()))
        self._drop_mask = np.array([c not in self.stream2_dropped for c in self.controls])
        self.records: list[dict] = self.manifest["samples"]
        self.splits: dict[str, list[int]] = self.manifest["splits"]
        self._split_of = {i: s for s, ids in self.splits.items() for i in ids}

    def __len__(self) -> int:
        return len(self.records)

    def records_for(self, split: str | None = None, stream: str | None = None) -> list[dict]:
        """Manifest sample records, filtered by split and/or stream."""
        out = self.records
        if split is not None:
            out = [r for r in out if self._split_of.get(r["identity"]) == split]
        if stream is not None:
            out = [r for r in out if r["stream"] == stream]
        return out

    def split_of(self, identity: int) -> str | None:
        return self._split_of.get(identity)

    def load(self, record: dict | str) -> Sample:
        """Load one sample (by record or id)."""
        if isinstance(record, str):
            record = next((r for r in self.records if r["id"] == record), None)
            if record is None:
                raise DataError(f"{self.root}: no sample {record!r}")
        return load_sample(self.root / record["file"], record, self._drop_mask)


def load_sample(path: Path, record: dict, drop_mask: np.ndarray | None = None) -> Sample:
    """Read one ``samples/<id>.npz`` (``allow_pickle=False``)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            a = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise DataError(f"{path}: unreadable sample ({exc})") from None
    mask = a["control_mask"].astype(bool)
    if record.get("targets", record["stream"]) == "transfer" and drop_mask is not None:
        mask = mask & drop_mask
    return Sample(id=record["id"], identity=int(record["identity"]), stream=record["stream"],
                  targets=record.get("targets", "ict" if record["stream"] == "ict" else
                                     "transfer"),
                  vertices=a["vertices"], faces=a["faces"], deltas=a["deltas"],
                  control_mask=mask, landmarks=a["landmarks"],
                  landmark_face=a["landmark_face"], landmark_bary=a["landmark_bary"],
                  up=a["up"], forward=a["forward"], head_height=float(a["head_height"]),
                  eye_mask=a["eye_mask"].astype(bool))


def check_sample(arrays: dict[str, np.ndarray], where: str = "sample") -> None:
    """Raise DataError unless the arrays form a valid welded sample."""
    missing = [k for k in SAMPLE_KEYS if k not in arrays]
    if missing:
        raise DataError(f"{where}: missing arrays {missing}")
    v, f, d = arrays["vertices"], arrays["faces"], arrays["deltas"]
    n = len(v)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise DataError(f"{where}: bad vertices/faces shapes {v.shape} {f.shape}")
    if d.shape != (len(LEARNED), n, 3):
        raise DataError(f"{where}: deltas shape {d.shape}, expected {(len(LEARNED), n, 3)}")
    if len(f) == 0 or f.min() < 0 or f.max() >= n:
        raise DataError(f"{where}: face indices out of range")
    if not (np.isfinite(v).all() and np.isfinite(d).all()):
        raise DataError(f"{where}: non-finite vertices or deltas")
    if arrays["landmarks"].shape != (NUM_LANDMARKS, 3) or arrays["eye_mask"].shape != (n,):
        raise DataError(f"{where}: bad landmarks or eye_mask shape")


def save_sample(path: Path, arrays: dict[str, np.ndarray]) -> str:
    """Write a sample's (or the template embedding's) arrays atomically; returns the file's
    sha256."""
    from toporig_cli.core.files import atomic_open

    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path, "wb") as fh:
        np.savez_compressed(fh, **arrays)
    return hashlib.sha256(path.read_bytes()).hexdigest()
