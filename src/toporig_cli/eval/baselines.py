"""The methods ``toporig eval`` compares: the two networks and four non-learned baselines.

Dimension letters: V head vertices, F triangles, K controls, L = 478 landmarks, N ICT vertices.

Every method maps a neutral ``Head`` to (K, V, 3) float32 displacements in the head's own units
and frame, for ICT control names. Methods:

- ``zero``: no displacement. Always reported: under the §4.1 mask it is a strong number.
- ``rbf``: landmark-RBF deformation transfer of ICT's own deltas (fast, non-learned): the
  prior's correspondence (``prior.expressions``: trimmed similarity, thin-plate-spline warp of
  the template onto the head's landmarks, side- and normal-aware closest point) with ICT
  FaceKit itself as the template.
- ``prior``: the same correspondence from the bundled template (a remeshed, reshaped ICT
  identity), which needs no ICT download: ``toporig`` before its residual is trained.
- ``transfer``: the classical fit-and-transfer pipeline (``prior.transfer.fit_and_transfer``,
  paper App. A; ``toporig transfer``).
- ``toporig``: the default model, prior + the trained network's residual (weights + sidecar).
- ``toporig-paper``: the paper's network alone, predicting displacements outright (honours the
  checkpoint's ``landmarks`` and ``fourier`` training flags so ablation checkpoints are
  evaluated as trained).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from toporig_cli import controls as ctl
from toporig_cli.errors import InputError, LandmarkError

METHODS: tuple[str, ...] = ("toporig", "toporig-paper", "prior", "transfer", "rbf", "zero")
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
        rig_inputs: the welded mesh and ``LandmarkSet`` the rig works from, when the head was
            read from a file (``eval --heads``): ``toporig`` then holds the eyes as ``rig`` does
            (``rig.blinks.hold_eyes``), a blink's eye drawn back with it, and ties the slivers
            (``rig.slivers``).
    """

    vertices: np.ndarray
    faces: np.ndarray
    landmarks: np.ndarray | None
    up: np.ndarray
    forward: np.ndarray
    name: str = "head"
    rig_inputs: tuple[Any, Any] | None = None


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


class PriorMethod(Method):
    """The correspondence prior alone (``prior.expressions.transfer_expressions``): landmark
    similarity + TPS warp of a rigged template, side- and normal-aware closest point.

    Args:
        template: a ``prior.template.Template``; None: the bundled one (the step-0 candidate of
            ``toporig``). ``rbf`` is this method on ICT FaceKit itself.
        config: ``PriorConfig``.
    """

    name = "prior"
    needs_landmarks = True

    def __init__(self, template: Any = None, config: Any = None, name: str | None = None,
                 refine: bool = True) -> None:
        from toporig_cli.prior.expressions import PriorConfig

        self.template = template
        self.config = config or PriorConfig()
        self.refine = refine
        if name:
            self.name = name

    def predict(self, head: Head, controls: tuple[str, ...]) -> np.ndarray:
        from toporig_cli.prior.expressions import transfer_expressions

        self._check(head)
        _ict_indices(controls)
        if self.refine:
            head = refined(head)
        return transfer_expressions(head.vertices, head.faces, head.landmarks, tuple(controls),
                                    self.template, self.config).deltas


def rbf_method(ict: Any, config: Any = None) -> PriorMethod:
    """``rbf``: classical landmark-RBF transfer (``prior.expressions.CLASSICAL``: TPS warp,
    side- and normal-aware closest point, deltas copied) from ICT FaceKit itself."""
    from toporig_cli.data.anchors import ict_landmark_anchors
    from toporig_cli.prior.expressions import CLASSICAL
    from toporig_cli.prior.template import Template

    return PriorMethod(Template.from_ict(ict, ict_landmark_anchors(ict)), config or CLASSICAL,
                       refine=False,
                       name="rbf")


class FitTransfer(Method):
    """The classical fit-and-transfer rig (``prior.transfer.fit_and_transfer``)."""

    name = "transfer"
    needs_landmarks = True

    def __init__(self, ict: Any) -> None:
        from toporig_cli.data.anchors import ict_landmark_anchors

        self.ict = ict
        self.anchors = ict_landmark_anchors(ict)

    def predict(self, head: Head, controls: tuple[str, ...]) -> np.ndarray:
        from toporig_cli.prior.transfer import fit_and_transfer

        self._check(head)
        res = fit_and_transfer(head.vertices, head.faces, head.landmarks, self.ict,
                               tuple(controls), template_anchors=self.anchors)
        return np.asarray(res.deltas, np.float32)


class TopoRigMethod(Method):
    """A trained model on one head: the corrective form (the bundled template's prior plus its
    template-space correction, ``model.correction``, and the network's residual,
    ``rig.predict.correct_prior``; ``toporig``) or the paper's network alone
    (``rig.predict.predict_displacements``; ``toporig-paper``).

    Args:
        weights: a ``.safetensors`` file with its ``.json`` sidecar; None: the bundled weights
            of ``model``.
        model: "toporig" or "paper" (which bundled weights; the file's config decides the form).
        correction: a prior-correction file; None: the bundled one (if any).
    """

    name = "toporig"

    def __init__(self, weights: Path | None = None, device: str = "cpu",
                 model: str = "toporig", correction: Path | None = None) -> None:
        from toporig_cli.model.bundled import load_rigger
        from toporig_cli.model.correction import load_correction

        self.net, self.meta = load_rigger(weights, device, model)  # torch only for a network
        self.correction = load_correction(correction) if self.net.corrective else None
        self.weights = weights
        self.device = device
        self.name = "toporig" if model == "toporig" else "toporig-paper"
        self.needs_landmarks = self.net.corrective
        cfg = self.meta.get("train_config", {}) or {}
        self.use_landmarks = bool(cfg.get("landmarks", True))
        self.fourier = bool(cfg.get("fourier", True))

    def predict(self, head: Head, controls: tuple[str, ...]) -> np.ndarray:
        from toporig_cli.model.inputs import mesh_inputs
        from toporig_cli.model.correction import corrected_deltas
        from toporig_cli.prior.expressions import transfer_expressions
        from toporig_cli.rig.lid_shut import prior_config
        from toporig_cli.rig.predict import correct_prior, predict_displacements

        _ict_indices(controls)
        self._check(head)
        head = refined(head)
        eyes = _rig_eyes(head)
        verts = np.asarray(head.vertices, np.float64)
        faces = np.asarray(head.faces, np.int64)
        lmk = head.landmarks if self.use_landmarks else None
        if not self.net.corrective:
            deltas = predict_displacements(self.net, verts, faces, lmk, head.up, head.forward,
                                           tuple(controls), device=self.device,
                                           fourier=self.fourier)
        else:
            prior = transfer_expressions(verts, faces, head.landmarks, tuple(controls),
                                         config=prior_config(eyes))
            deltas = corrected_deltas(prior, self.correction)
            if not self.net.residual_is_zero():
                deltas = correct_prior(self.net,
                                       mesh_inputs(verts, faces, lmk, head.up, head.forward),
                                       deltas, prior.confidence, tuple(controls),
                                       device=self.device, fourier=self.fourier)
        return _as_rigged(deltas, tuple(controls), head, eyes)


def _as_rigged(deltas: np.ndarray, controls: tuple[str, ...], head: Head, eyes: list
               ) -> np.ndarray:
    """``deltas`` as ``rig`` ships them: the slivers tied (``rig.slivers``) and, where the
    head has rig inputs, its ``eyes`` (``_rig_eyes``) held first (``rig.blinks.hold_eyes``)."""
    from toporig_cli.rig.slivers import sliver_groups, tie_slivers

    if head.rig_inputs is None:
        out = np.array(deltas, np.float32)
        tie_slivers(out, sliver_groups(head.vertices, head.faces))
        return out
    from toporig_cli.rig.blinks import hold_eyes

    mesh, lm = head.rig_inputs
    out = np.array(deltas, np.float32)
    if eyes:
        held = hold_eyes(out, controls, eyes, mesh.vertices, mesh.faces,
                         frame=(lm.up, lm.forward))
        for name, (e_i, shift) in held.recess.items():
            out[controls.index(name), eyes[e_i].vertices] += shift.astype(np.float32)
    still = np.concatenate([e.vertices for e in eyes]) if eyes else None
    tie_slivers(out, sliver_groups(mesh.vertices, mesh.faces, still))
    return out


def refined(head: Head) -> Head:
    """``head`` with its detected landmarks refined as ``rig`` refines them (``prior.refine``):
    toporig's own step, so the classical baselines keep the detector's."""
    from dataclasses import replace

    from toporig_cli.prior.refine import refine_landmarks, refine_points

    if head.landmarks is None:
        return head
    if head.rig_inputs is not None:
        mesh, lm = head.rig_inputs
        lm = refine_landmarks(mesh, lm)
        return replace(head, landmarks=lm.points, rig_inputs=(mesh, lm))
    return replace(head, landmarks=refine_points(head.vertices, head.faces, head.landmarks)[0])


def _rig_eyes(head: Head) -> list:
    """The eyes ``rig`` finds on a head read from a file (``rig.eyes.find_eyes``); none for a
    data set's head or where none is found."""
    if head.rig_inputs is None:
        return []
    from toporig_cli.rig.eyes import find_eyes

    try:
        return find_eyes(*head.rig_inputs)
    except LandmarkError:
        return []


def parse_methods(spec: str | None) -> tuple[str, ...]:
    """``--methods`` text -> method names in table order, ``zero`` always included."""
    names = [m.strip() for m in (spec or ",".join(METHODS)).split(",") if m.strip()]
    unknown = [m for m in names if m not in METHODS]
    if unknown:
        raise InputError(f"unknown method(s) {', '.join(unknown)}; known: {', '.join(METHODS)}")
    wanted = set(names) | {"zero"}
    return tuple(m for m in METHODS if m in wanted)


def make_methods(names: tuple[str, ...], weights: Path | None = None,
                 ict_path: Path | None = None, device: str = "cpu",
                 correction: Path | None = None) -> list[Method]:
    """Build the named methods; ICT FaceKit is loaded once, only if a baseline needs it.
    ``weights`` and ``correction`` (``model.correction``) replace the bundled ones of
    ``toporig``."""
    from toporig_cli.errors import WeightsError
    from toporig_cli.model.bundled import bundled_weights

    ict = None
    if {"transfer", "rbf"} & set(names):
        from toporig_cli.data.ict import load_ict

        ict = load_ict(ict_path)
    out: list[Method] = []
    for n in names:
        if n in ("toporig", "toporig-paper"):
            model = "toporig" if n == "toporig" else "paper"
            given = weights if n == "toporig" else None
            if given is None and not bundled_weights(model).is_file():
                raise WeightsError(f"this install has no bundled {n} weights: pass --weights "
                                   f"FILE or leave {n} out of --methods")
            out.append(TopoRigMethod(given, device, model,
                                     correction if n == "toporig" else None))
        elif n == "prior":
            out.append(PriorMethod())
        elif n == "transfer":
            out.append(FitTransfer(ict))
        elif n == "rbf":
            out.append(rbf_method(ict))
        elif n == "zero":
            out.append(ZeroMethod())
    return out
