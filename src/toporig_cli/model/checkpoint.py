"""Weights on disk: ``NAME.safetensors`` (tensors, no pickle) + ``NAME.json`` (config, controls,
data settings, metrics). Nothing here runs code from a data file."""

from __future__ import annotations

import json
from pathlib import Path

from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from toporig_cli.core.files import atomic_path, atomic_write_bytes
from toporig_cli.errors import WeightsError
from toporig_cli.model.bundled import MODELS, bundled_weights  # noqa: F401 (re-exported)
from toporig_cli.model.network import NetworkConfig, TopoRigNet

WEIGHTS_FORMAT = "toporig-weights/1"


def save_weights(path: Path, net: TopoRigNet, meta: dict) -> None:
    """Write ``path`` (.safetensors) and its ``.json`` sidecar atomically."""
    path = Path(path)
    state = {k: v.detach().cpu().contiguous() for k, v in net.state_dict().items()}
    with atomic_path(path) as tmp:
        save_file(state, str(tmp))
    sidecar = {"format": WEIGHTS_FORMAT, "config": net.cfg.to_dict(), **meta}
    atomic_write_bytes(path.with_suffix(".json"), json.dumps(sidecar, indent=2).encode())


def load_weights(path: Path | None = None, device: str = "cpu", model: str = "toporig"
                 ) -> tuple[TopoRigNet, dict]:
    """Load a network and its sidecar metadata; the bundled weights of ``model`` when ``path``
    is None."""
    path = Path(path) if path else bundled_weights(model)
    sidecar = path.with_suffix(".json")
    if not path.is_file():
        raise WeightsError(f"{path}: no such weights file")
    try:
        meta = json.loads(sidecar.read_text())
        cfg = NetworkConfig(**meta["config"])
        net = TopoRigNet(cfg)
        net.load_state_dict(load_file(str(path), device=device))
    except FileNotFoundError:
        raise WeightsError(f"{sidecar}: the weights' JSON sidecar is missing") from None
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise WeightsError(f"{sidecar}: not a TopoRig weights sidecar ({exc})") from None
    except (SafetensorError, RuntimeError, OSError) as exc:
        raise WeightsError(f"{path}: cannot load weights ({exc})") from None
    return net.to(device).eval(), meta
