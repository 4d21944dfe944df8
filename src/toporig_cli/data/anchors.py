"""The ICT neutral's MediaPipe-478 landmark embedding, detected once and cached."""

from __future__ import annotations

import hashlib
import logging
from typing import Any

import numpy as np

from toporig_cli.core.files import atomic_open
from toporig_cli.prior.fit import FIT_REGION, TemplateAnchors
from toporig_cli.prior.transfer import ict_range

log = logging.getLogger(__name__)

ANCHOR_VERSION = "toporig-ict-landmarks/1"
IRIS = np.arange(468, 478)


def ict_landmark_anchors(ict: Any, cache: bool = True) -> TemplateAnchors:
    """The ICT neutral's MediaPipe-478 landmark embedding: ``detect_landmarks`` run once on the
    face/head region plus eyeballs (as a user's head would be), cached under the ICT cache.

    Iris points are dropped (NaN anchors): they are synthesized by the detector.
    """
    from toporig_cli.data.ict import cache_root
    from toporig_cli.landmarks import detect_landmarks

    neutral = np.asarray(ict.neutral, np.float64)
    tris = np.asarray(ict.triangles, np.int64)
    eyes = ict_range(ict, "eyeballs", (21451, 24590))
    keep = np.flatnonzero((tris <= FIT_REGION[1]).all(1)
                          | ((tris >= eyes[0]) & (tris < eyes[1])).all(1))
    h = hashlib.sha1(ANCHOR_VERSION.encode())
    for a in (neutral, tris[keep]):
        h.update(str((a.dtype, a.shape)).encode())
        h.update(np.ascontiguousarray(a).tobytes())
    path = cache_root() / "ict-cache" / f"ict-landmarks-{h.hexdigest()[:16]}.npz"
    if cache and path.is_file():
        try:
            with np.load(path, allow_pickle=False) as z:
                face, bary = z["face"], z["bary"]
            if face.shape == (478,) and bary.shape == (478, 3):
                return TemplateAnchors.from_faces(tris, face, bary)
            log.warning("ICT landmark cache %s has wrong shapes; rebuilding", path)
        except (OSError, ValueError, KeyError) as exc:
            log.warning("ICT landmark cache %s unreadable (%s); rebuilding", path, exc)
    ls = detect_landmarks(neutral, tris[keep], up=np.array([0.0, 1.0, 0.0]),
                          forward=np.array([0.0, 0.0, 1.0]))
    face = np.where(ls.face >= 0, keep[np.maximum(ls.face, 0)], -1)
    face[IRIS] = -1
    bary = np.where(face[:, None] >= 0, ls.bary, 0.0)
    if cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_open(path, "wb") as fh:
            np.savez(fh, face=face, bary=bary)
    return TemplateAnchors.from_faces(tris, face, bary)
