"""The methods ``toporig eval`` compares: the network and three non-learned baselines.

Dimension letters: V head vertices, F triangles, K controls, L = 478 landmarks, N ICT vertices.

Every method maps a neutral ``Head`` to (K, V, 3) float32 displacements in the head's own units
and frame, for ICT control names. Methods:

- ``zero``: no displacement. Always reported: under the §4.1 mask it is a strong number.
- ``rbf``: landmark-RBF deformation transfer of ICT's deltas (fast, non-learned). The ICT
  neutral's MediaPipe-478 landmarks are aligned to the head's by a trimmed similarity, a
  thin-plate-spline warp takes the aligned ICT landmarks onto the head's (deltas carried through
  its Jacobian), and every head vertex takes the delta at its closest point (normal-compatible)
  on the warped ICT surface.
- ``transfer``: the classical fit-and-transfer pipeline (``data.fitting.fit_and_transfer``,
  paper App. A; ``toporig transfer``).
- ``toporig``: the trained network (weights + sidecar; honours the checkpoint's ``landmarks``
  and ``fourier`` training flags so ablation checkpoints are evaluated as trained).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from toporig_cli import controls as ctl
from toporig_cli.errors import InputError, LandmarkError

METHODS: tuple[str, ...] = ("toporig", "transfer", "rbf", "zero")
"""Every method name ``--methods`` accepts, in table order."""


@dataclass
class Head:
    """A neutral head as the methods see it.

    Attributes:
        vertices: (V, 3) float64 welded vertices, any units and pose.
        faces: (F, 3) int64 triangles.
        landmarks: (L, 3) float64 MediaPipe-478 points on the surface (NaN where missing),
            or None when none could be found.
        up, forward: (3,) head frame (up axis; direction the face looks).
        name: for messages.
    """

    vertices: np.ndarray
    faces: np.ndarray
    landmarks: np.ndarray | None
    up: np.ndarray
    forward: np.ndarray
    name: str = "head"


class Method:
    """A rigging method: ``predict(head, controls) -> (K, V, 3)``."""

    name: str = "method"
    needs_landmarks: bool = False

    def predict(self, head: Head, controls: tuple[str, ...]) -> np.ndarray:
        raise NotImplementedError

    def _check(self, head: Head) -> None:
        if self.needs_landmarks and (head.landmarks is None
                                     or np.isfinite(head.landmarks).all(1).sum() < 4):
            raise LandmarkError(f"{head.name}: method {self.name!r} needs landmarks")


class ZeroMethod(Method):
    """No displacement at all."""

    name = "zero"

    def predict(self, head: Head, controls: tuple[str, ...]) -> np.ndarray:
        return np.zeros((len(controls), len(head.vertices), 3), np.float32)


def _ict_indices(controls: tuple[str, ...]) -> list[int]:
    unknown = [c for c in controls if c not in ctl.ICT_NAMES]
    if unknown:
        raise InputError(f"unknown controls: {', '.join(unknown)}")
    return [ctl.ICT_NAMES.index(c) for c in controls]


def source_region(ict: Any) -> tuple[np.ndarray, np.ndarray]:
    """ICT vertices (N',) int64 and triangles (T, 3) (into the full ICT vertex list) that the RBF
    baseline transfers from: the face/head region plus eyeballs, teeth, gums and tongue."""
    from toporig_cli.data.fitting import CARRIED_PARTS, FIT_REGION

    keep = np.zeros(len(ict.neutral), bool)
    keep[FIT_REGION[0]:FIT_REGION[1] + 1] = True
    for part, default in CARRIED_PARTS:
        lo, hi = getattr(ict, "ranges", {}).get(part, default)
        keep[lo:hi + 1] = True
    tris = np.asarray(ict.triangles, np.int64)
    return np.flatnonzero(keep), tris[keep[tris].all(1)]


def tps_warp(src: np.ndarray, dst: np.ndarray, points: np.ndarray,
             smoothing: float = 1e-3, jacobian: bool = False
             ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Thin-plate-spline (r, affine part) warp that takes ``src`` (L, 3) near ``dst`` (L, 3),
    applied to ``points`` (N, 3). ``smoothing`` is relative to the landmarks' mean squared
    spread (regularizes noisy detections). With ``jacobian`` also returns the warp's (N, 3, 3)
    Jacobian (central differences), which carries displacements: d' = J d."""
    from scipy.interpolate import RBFInterpolator

    spread = float(((src - src.mean(0)) ** 2).sum(1).mean())
    rbf = RBFInterpolator(src, dst - src, kernel="thin_plate_spline", degree=1,
                          smoothing=smoothing * spread)
    warped = points + rbf(points)
    if not jacobian:
        return warped
    h = 1e-3 * np.sqrt(spread)
    jac = np.empty((len(points), 3, 3))
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        jac[:, :, i] = (rbf(points + e) - rbf(points - e)) / (2 * h)
    jac += np.eye(3)
    return warped, jac


class RBFTransfer(Method):
    """Landmark similarity + TPS warp of ICT, then closest-point transfer of its deltas.

    Args:
        ict: an ``ICTModel``.
        anchors: the ICT neutral's MediaPipe-478 embedding (default
            ``data.fitting.ict_landmark_anchors``).
        outlier_ratio: landmarks farther than this x the median residual after the similarity
            are left out of the warp (bad detections).
        smoothing: TPS regularization relative to the landmarks' mean squared spread. Chosen
            on the val split of a built set (MAE 0.227 / 0.207 / 0.199 mm at 0.01 / 0.3 / 3):
            detection noise makes a tight warp hurt; 1.0 keeps a soft non-rigid part.
        carry_jacobian: carry each delta through the warp's Jacobian (d' = J d) rather than
            as is (off: with noisy landmarks the Jacobian made errors ~1.5x larger).
    """

    name = "rbf"
    needs_landmarks = True

    def __init__(self, ict: Any, anchors: Any = None, outlier_ratio: float = 4.0,
                 smoothing: float = 1.0, carry_jacobian: bool = False) -> None:
        from toporig_cli.data.fitting import ict_landmark_anchors

        self.ict = ict
        self.anchors = anchors if anchors is not None else ict_landmark_anchors(ict)
        self.template_landmarks = self.anchors.evaluate(np.asarray(ict.neutral, np.float64))
        self.src_ids, self.src_tris = source_region(ict)
        self.outlier_ratio = outlier_ratio
        self.smoothing = smoothing
        self.carry_jacobian = carry_jacobian

    def predict(self, head: Head, controls: tuple[str, ...]) -> np.ndarray:
        from toporig_cli.data.fitting import align_landmarks, vertex_normals
        from toporig_cli.data.transfer import closest_on_surface

        self._check(head)
        kidx = _ict_indices(controls)
        pts = np.asarray(head.landmarks, np.float64)
        tmpl = self.template_landmarks
        to_ict, _ = align_landmarks(pts, tmpl)
        tv = to_ict.apply(np.asarray(head.vertices, np.float64))
        tlm = to_ict.apply(pts)
        ok = np.isfinite(tlm).all(1) & np.isfinite(tmpl).all(1)
        res = np.linalg.norm(tlm - tmpl, axis=1)
        ok &= res <= self.outlier_ratio * np.median(res[ok])
        neutral = np.asarray(self.ict.neutral, np.float64)
        warped = neutral.copy()
        jac = np.broadcast_to(np.eye(3), (len(neutral), 3, 3)).copy()
        warped[self.src_ids], jac[self.src_ids] = tps_warp(
            tmpl[ok], tlm[ok], neutral[self.src_ids], self.smoothing, jacobian=True)
        face, bary, _, _ = closest_on_surface(warped, self.src_tris, tv,
                                              vertex_normals(tv, np.asarray(head.faces)))
        corners = self.src_tris[face]  # (V, 3)
        expr = np.asarray(self.ict.expressions, np.float32)[kidx]  # (K, N, 3)
        if self.carry_jacobian:
            expr = np.einsum("nij,knj->kni", jac.astype(np.float32), expr)
        out = np.einsum("vj,kvjc->kvc", bary.astype(np.float32), expr[:, corners])
        return to_ict.inverse().apply_vectors(out).astype(np.float32)


class FitTransfer(Method):
    """The classical fit-and-transfer rig (``data.fitting.fit_and_transfer``)."""

    name = "transfer"
    needs_landmarks = True

    def __init__(self, ict: Any) -> None:
        from toporig_cli.data.fitting import ict_landmark_anchors

        self.ict = ict
        self.anchors = ict_landmark_anchors(ict)

    def predict(self, head: Head, controls: tuple[str, ...]) -> np.ndarray:
        from toporig_cli.data.fitting import fit_and_transfer

        self._check(head)
        res = fit_and_transfer(head.vertices, head.faces, head.landmarks, self.ict,
                               tuple(controls), template_anchors=self.anchors)
        return np.asarray(res.deltas, np.float32)


class TopoRigMethod(Method):
    """The trained network on one head (``rig.predict.predict_displacements``: features, one
    shared encoding, control-chunked decoding).

    Args:
        weights: a ``.safetensors`` file with its ``.json`` sidecar; None: the bundled weights.
    """

    name = "toporig"

    def __init__(self, weights: Path | None = None, device: str = "cpu") -> None:
        from toporig_cli.model.checkpoint import load_weights

        self.net, self.meta = load_weights(weights, device)
        self.net.eval()
        self.weights = weights
        self.device = device
        cfg = self.meta.get("train_config", {}) or {}
        self.use_landmarks = bool(cfg.get("landmarks", True))
        self.fourier = bool(cfg.get("fourier", True))

    def predict(self, head: Head, controls: tuple[str, ...]) -> np.ndarray:
        from toporig_cli.rig.predict import predict_displacements

        _ict_indices(controls)
        lmk = head.landmarks if self.use_landmarks else None
        return predict_displacements(self.net, np.asarray(head.vertices, np.float64),
                                     np.asarray(head.faces, np.int64), lmk, head.up,
                                     head.forward, tuple(controls), device=self.device,
                                     fourier=self.fourier)


def parse_methods(spec: str | None) -> tuple[str, ...]:
    """``--methods`` text -> method names in table order, ``zero`` always included."""
    names = [m.strip() for m in (spec or ",".join(METHODS)).split(",") if m.strip()]
    unknown = [m for m in names if m not in METHODS]
    if unknown:
        raise InputError(f"unknown method(s) {', '.join(unknown)}; known: {', '.join(METHODS)}")
    wanted = set(names) | {"zero"}
    return tuple(m for m in METHODS if m in wanted)


def make_methods(names: tuple[str, ...], weights: Path | None = None,
                 ict_path: Path | None = None, device: str = "cpu") -> list[Method]:
    """Build the named methods; ICT FaceKit is loaded once, only if a baseline needs it."""
    ict = None
    if {"transfer", "rbf"} & set(names):
        from toporig_cli.data.ict import load_ict

        ict = load_ict(ict_path)
    out: list[Method] = []
    for n in names:
        if n == "toporig":
            from toporig_cli.errors import WeightsError
            from toporig_cli.model.checkpoint import bundled_weights

            if weights is None and not bundled_weights().is_file():
                raise WeightsError("this install has no bundled weights: pass --weights FILE "
                                   "or leave toporig out of --methods")
            out.append(TopoRigMethod(weights, device))
        elif n == "transfer":
            out.append(FitTransfer(ict))
        elif n == "rbf":
            out.append(RBFTransfer(ict))
        elif n == "zero":
            out.append(ZeroMethod())
    return out
