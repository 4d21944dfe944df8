"""Which weights ``rig`` runs, told without torch: the bundled files, and the default model with
an untrained residual (``PriorOnly``), which needs neither the network nor torch (about 2 s of
import a run, paid by every head a batch script rigs one process at a time).

A corrective network whose residual head (the last layer of ``displacement``) is exactly zero
outputs the prior unchanged (``TopoRigNet.residual_is_zero``), so ``load_rigger`` reads just
that layer with numpy and the sidecar's config; anything else goes to
``model.checkpoint.load_weights``.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from toporig_cli.errors import WeightsError

if TYPE_CHECKING:
    from toporig_cli.model.network import TopoRigNet

MODELS: dict[str, str] = {"toporig": "toporig.safetensors",
                          "paper": "toporig-paper.safetensors"}
"""Bundled weights per ``--model``: the corrective network (prior + residual), and the paper's
network that predicts displacements outright."""


def bundled_weights(model: str = "toporig") -> Path:
    """The weights shipped with the package for ``model`` (``MODELS``)."""
    if model not in MODELS:
        raise WeightsError(f"--model must be one of {', '.join(MODELS)}, got {model!r}")
    return Path(str(resources.files("toporig_cli.weights") / MODELS[model]))


@dataclass(frozen=True)
class PriorOnly:
    """The corrective model with a zero residual: what ``rig`` runs is the prior plus the
    bundled correction, exactly as the network would give it. ``meta``: the weights' sidecar."""

    meta: dict
    corrective = True

    def residual_is_zero(self) -> bool:
        return True


def load_rigger(path: Path | None = None, device: str = "cpu", model: str = "toporig"
                ) -> tuple[TopoRigNet | PriorOnly, dict]:
    """The model ``rig`` runs from ``path`` (default: the bundled weights of ``model``):
    ``PriorOnly`` for corrective weights whose residual head is zero, else the network
    (``load_weights``, which also gives every error its message)."""
    path = Path(path) if path else bundled_weights(model)
    meta = _zero_residual_meta(path)
    if meta is not None:
        return PriorOnly(meta), meta
    from toporig_cli.model.checkpoint import load_weights

    return load_weights(path, device, model)


def _zero_residual_meta(path: Path) -> dict | None:
    """The sidecar of corrective weights at ``path`` whose residual head is all zeros; None
    otherwise, or when anything cannot be read (``load_weights`` then says what)."""
    from safetensors import SafetensorError, safe_open

    try:
        meta = json.loads(path.with_suffix(".json").read_text())
        if not int(meta["config"].get("prior_dim", 0)) > 0:
            return None
        with safe_open(str(path), framework="numpy") as f:
            layers = [int(m.group(1)) for k in f.keys()
                      if (m := re.fullmatch(r"displacement\.(\d+)\.weight", k))]
            if not layers:
                return None
            last = f"displacement.{max(layers)}"
            head = [f.get_tensor(f"{last}.weight"), f.get_tensor(f"{last}.bias")]
    except (OSError, ValueError, KeyError, TypeError, AttributeError, SafetensorError):
        return None
    return meta if all(np.all(t == 0) for t in head) else None
