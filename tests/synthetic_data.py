"""A tiny data set in the ``toporig data build`` format, made from a sphere, for model tests."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import trimesh

from toporig_cli.controls import LEARNED


def synthetic_sample(rng: np.random.Generator, subdivisions: int = 3) -> dict[str, np.ndarray]:
    """A squashed icosphere 'head' with a smooth, localized bump field per learned control."""
    sphere = trimesh.creation.icosphere(subdivisions)
    v = sphere.vertices * np.array([0.8, 1.1, 0.9]) * rng.uniform(8, 12)
    centres = trimesh.creation.icosphere(2).vertices[:len(LEARNED)] * np.linalg.norm(v, axis=1).max()
    d2 = ((v[None] - centres[:, None]) ** 2).sum(-1)
    amp = np.exp(-d2 / (2 * (0.3 * np.ptp(v[:, 1])) ** 2))[..., None]
    deltas = amp * np.array([0.0, 0.4, 0.2]) * np.linspace(0.5, 1.5, len(LEARNED))[:, None, None]
    lmk_idx = rng.choice(len(v), 478, replace=False)
    faces = sphere.faces
    lface = np.array([np.flatnonzero((faces == i).any(1))[0] for i in lmk_idx])
    bary = (faces[lface] == lmk_idx[:, None]).astype(np.float32)
    return {"vertices": v.astype(np.float32), "faces": faces.astype(np.int32),
            "deltas": deltas.astype(np.float16), "control_mask": np.ones(len(LEARNED), bool),
            "landmarks": v[lmk_idx].astype(np.float32), "landmark_face": lface.astype(np.int32),
            "landmark_bary": bary, "up": np.array([0, 1, 0], np.float32),
            "forward": np.array([0, 0, 1], np.float32),
            "head_height": np.float32(np.ptp(v[:, 1])), "eye_mask": np.zeros(len(v), bool)}


def write_synthetic_dataset(root: Path, identities: int = 4, seed: int = 0) -> Path:
    """Identities split train / val / test as all-but-two / one / one."""
    rng = np.random.default_rng(seed)
    (root / "samples").mkdir(parents=True, exist_ok=True)
    samples = []
    for i in range(identities):
        for stream in ("ict", "transfer"):
            sid = f"{i:06d}_{stream}"
            np.savez(root / "samples" / f"{sid}.npz", **synthetic_sample(rng))
            samples.append({"id": sid, "identity": i, "stream": stream,
                            "file": f"samples/{sid}.npz"})
    ids = list(range(identities))
    manifest = {"format": "toporig-data/1", "controls": list(LEARNED), "stream2_dropped": [],
                "splits": {"train": ids[:-2], "val": ids[-2:-1], "test": ids[-1:]},
                "samples": samples, "settings": {"synthetic": True}, "hashes": {}}
    (root / "manifest.json").write_text(json.dumps(manifest))
    return root
