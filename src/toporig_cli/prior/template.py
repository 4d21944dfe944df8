"""The rigged template the prior carries expressions from.

Two kinds, one type:
- ``Template.from_ict``: ICT FaceKit itself (face/head region with the mouth and eye sockets,
  eyeballs, teeth, gums, tongue), for the ``rbf`` baseline and for building;
- the bundled template (``bundled_template``): a head our data pipeline generated from ICT
  (reshaped identity, remeshed, its 53 expressions carried exactly through the remesh, and
  eyelash cards; see ``data.template``). It ships with the package, so ``toporig rig`` needs no
  ICT download.

Dimension letters: N template vertices, T triangles, K = 53 controls (ICT order), L = 478.
Units are ICT centimetres, Y up, the face looking +Z.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from toporig_cli.controls import ICT_NAMES, NUM_CONTROLS
from toporig_cli.errors import WeightsError
from toporig_cli.prior.fit import FIT_REGION, TemplateAnchors
from toporig_cli.prior.transfer import CARRIED_PARTS, INNER_SKIN, ict_range

TEMPLATE_FORMAT = "toporig-template/1"
GROUPS: tuple[str, ...] = ("skin", "eyeballs", "teeth", "gums_tongue", "eyelashes")
"""Part group of every template vertex, by index."""
LASHES = GROUPS.index("eyelashes")
"""The bundled template's eyelash cards (``data.template.append_eyelashes``): carried with the
warp like the eyeballs, never registered, and a source for the head's own lashes."""


def sided(group: np.ndarray) -> np.ndarray:
    """(N,) bool: vertices of ``group`` (N,) ``GROUPS`` indices that keep lip/lid seam labels
    (skin, and the lashes on either lid)."""
    return (group == 0) | (group == LASHES)


def ict_region(ict: Any) -> tuple[np.ndarray, np.ndarray]:
    """ICT vertex ids of the template's region (sorted) and their ``GROUPS`` index: the
    face/head region and ``INNER_SKIN`` as skin, then the carried parts."""
    group = np.full(len(ict.neutral), -1, np.int64)
    group[FIT_REGION[0]:FIT_REGION[1] + 1] = 0
    for part, default in INNER_SKIN:
        lo, hi = ict_range(ict, part, default)
        group[lo:hi] = 0
    for part, default in CARRIED_PARTS:
        lo, hi = ict_range(ict, part, default)
        group[lo:hi] = GROUPS.index(part)
    keep = np.flatnonzero(group >= 0)
    return keep, group[keep]


@dataclass
class Template:
    """Attributes:
        vertices: (N, 3) float64 neutral.
        faces: (T, 3) int64 triangles.
        deltas: (K, N, 3) float32 expression deltas, ``controls.ICT_NAMES`` order.
        group: (N,) int64 index into ``GROUPS``.
        anchors: the 478 MediaPipe landmarks as vertex combinations (NaN weights: missing).
        name: where it came from.
        identity: (M, N, 3) float32 ICT's identity modes on these vertices (mode k =
            identityK - neutral), which ``prior.identity`` fits to a head; None: not carried.
    """

    vertices: np.ndarray
    faces: np.ndarray
    deltas: np.ndarray
    group: np.ndarray
    anchors: TemplateAnchors
    name: str = "template"
    identity: np.ndarray | None = None

    @property
    def landmarks(self) -> np.ndarray:
        """(L, 3) landmark positions on the neutral (NaN where missing)."""
        return self.anchors.evaluate(self.vertices)

    @classmethod
    def from_ict(cls, ict: Any, anchors: TemplateAnchors) -> "Template":
        """ICT's face/head region and inner skin (``INNER_SKIN``) plus its eyeballs, teeth, gums
        and tongue, re-indexed.
        ``anchors``: the ICT neutral's landmark embedding (``data.anchors``)."""
        n = len(ict.neutral)
        keep, kept_group = ict_region(ict)
        group = np.full(n, -1, np.int64)
        group[keep] = kept_group
        new = np.full(n, -1, np.int64)
        new[keep] = np.arange(len(keep))
        tris = np.asarray(ict.triangles, np.int64)
        tris = new[tris[(group[tris] >= 0).all(1)]]
        ids = new[anchors.ids]
        weights = np.where((ids >= 0).all(1, keepdims=True), anchors.weights, np.nan)
        return cls(vertices=np.asarray(ict.neutral, np.float64)[keep], faces=tris,
                   deltas=np.asarray(ict.expressions, np.float32)[:, keep], group=group[keep],
                   anchors=TemplateAnchors(np.maximum(ids, 0), weights), name="ICT FaceKit",
                   identity=np.asarray(ict.identity_modes, np.float32)[:, keep])

    def save(self, path: Path) -> None:
        """Write a ``.safetensors`` file (deltas as float16) atomically."""
        from safetensors.numpy import save_file

        from toporig_cli.core.files import atomic_path

        tensors = {"vertices": self.vertices.astype(np.float32),
                   "faces": self.faces.astype(np.int32),
                   "deltas": self.deltas.astype(np.float16),
                   "group": self.group.astype(np.int8),
                   "anchor_ids": self.anchors.ids.astype(np.int32),
                   "anchor_weights": self.anchors.weights.astype(np.float32)}
        if self.identity is not None:
            tensors["identity"] = self.identity.astype(np.float16)
        tensors = {k: np.ascontiguousarray(v) for k, v in tensors.items()}  # raw buffers
        with atomic_path(Path(path)) as tmp:
            save_file(tensors, str(tmp), metadata={"format": TEMPLATE_FORMAT, "name": self.name})

    @classmethod
    def load(cls, path: Path) -> "Template":
        """Read a template written by ``save`` (no pickle); WeightsError when it is not one."""
        from safetensors import SafetensorError, safe_open

        try:
            with safe_open(str(path), "np") as fh:
                meta = fh.metadata() or {}
                t = {k: fh.get_tensor(k) for k in fh.keys()}
        except (OSError, SafetensorError) as exc:
            raise WeightsError(f"{path}: not a readable template ({exc})") from exc
        need = ("vertices", "faces", "deltas", "group", "anchor_ids", "anchor_weights")
        if meta.get("format") != TEMPLATE_FORMAT or any(k not in t for k in need):
            raise WeightsError(f"{path}: not a {TEMPLATE_FORMAT} file")
        n = len(t["vertices"])
        ok = (t["deltas"].shape == (NUM_CONTROLS, n, 3) and t["group"].shape == (n,)
              and t["faces"].ndim == 2 and t["faces"].shape[1] == 3
              and 0 <= t["faces"].min() and t["faces"].max() < n
              and t["anchor_ids"].shape == (478, 3) and t["anchor_ids"].max() < n
              and ("identity" not in t or (t["identity"].ndim == 3
                                           and t["identity"].shape[1:] == (n, 3))))
        if not ok:
            raise WeightsError(f"{path}: template arrays have inconsistent shapes")
        return cls(vertices=t["vertices"].astype(np.float64), faces=t["faces"].astype(np.int64),
                   deltas=t["deltas"].astype(np.float32), group=t["group"].astype(np.int64),
                   anchors=TemplateAnchors(t["anchor_ids"].astype(np.int64),
                                           t["anchor_weights"].astype(np.float64)),
                   name=meta.get("name", Path(path).name),
                   identity=t["identity"].astype(np.float32) if "identity" in t else None)


def bundled_template_path() -> Path:
    """The template shipped with the package (``weights/template.safetensors``)."""
    return Path(str(resources.files("toporig_cli.weights") / "template.safetensors"))


_BUNDLED: Template | None = None


def bundled_template() -> Template:
    """The shipped template, loaded once per process."""
    global _BUNDLED
    if _BUNDLED is None:
        path = bundled_template_path()
        if not path.is_file():
            raise WeightsError(f"this install has no prior template ({path}); rebuild it with "
                               "`toporig data template --ict DIR`")
        _BUNDLED = Template.load(path)
    return _BUNDLED


def control_index(controls: tuple[str, ...]) -> list[int]:
    """ICT indices of control names (ValueError on unknown names)."""
    unknown = [c for c in controls if c not in ICT_NAMES]
    if unknown:
        raise ValueError(f"unknown controls {unknown}")
    return [ICT_NAMES.index(c) for c in controls]
