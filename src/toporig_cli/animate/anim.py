"""Capture -> glTF animation on a rigged GLB: morph-weight channels (+ head rotation).

Dimension letters: T frames, K = 53 ICT controls, M targets of one glTF mesh.

- Weights: every node whose mesh has morph targets gets a ``weights`` channel (LINEAR); its
  sampler output holds, per frame, the mesh's M targets in ``extras.targetNames`` order, each
  name mapped to an ICT control (``controls.to_ict_name``); targets no capture column drives get
  0. Several nodes instancing one mesh share its sampler.
- Gaze: when the capture has eye rotations (Live Link Face ``LeftEyeYaw``...), they drive the
  eight ``eyeLook*`` controls instead of the capture's own eyeLook columns: weight =
  clip(angle / max angle, 0, 1), max angles ``rig.gaze.DEFAULT_GAZE_MAX_DEG`` (the angle the rig
  turns an eye at weight 1). Yaw > 0 (toward the subject's left, +X) is ``eyeLookOut_L`` /
  ``eyeLookIn_R``; yaw < 0 is ``eyeLookIn_L`` / ``eyeLookOut_R``; pitch > 0 (down) is
  ``eyeLookDown``, pitch < 0 ``eyeLookUp``.
- Head: when the capture has head rotations, the scene's root nodes are put under one new node
  ``toporig_head`` whose ``rotation`` and ``translation`` channels turn the head about a pivot
  at the bottom centre of the meshes' bounding box (the neck), ``x -> R (x - c) + c``.
- Everything else of the document is kept (existing animations too); buffers are merged and
  images embedded as ``export.gltf`` does; the output is a GLB written atomically.
- ``fps`` resamples linearly onto a uniform grid from the first to the last capture time;
  ``smooth`` is the sigma (in output frames) of a Gaussian temporal filter (0: off).
"""

from __future__ import annotations

import logging
import os
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from toporig_cli.animate.capture import Capture, ict_sources
from toporig_cli.core.asset import Asset
from toporig_cli.controls import GAZE, ICT_NAMES, to_ict_name
from toporig_cli.core.files import atomic_write_bytes
from toporig_cli.errors import ExportError, InputError
from toporig_cli.io import load_asset

log = logging.getLogger(__name__)

ANIMATION_NAME = "toporig_capture"
HEAD_NODE_NAME = "toporig_head"
_ICT_INDEX = {n: i for i, n in enumerate(ICT_NAMES)}


def gaze_weights(eyes: np.ndarray, max_deg: dict[str, float] | None = None) -> np.ndarray:
    """(T, 2, 3) eye yaw/pitch/roll radians (left, right eye) -> (T, 8) weights of ``GAZE``.

    See the module docstring for the sign convention; roll is ignored."""
    from toporig_cli.rig.gaze import DEFAULT_GAZE_MAX_DEG

    lim = {**DEFAULT_GAZE_MAX_DEG, **(max_deg or {})}
    deg = np.degrees(np.asarray(eyes, np.float64))
    yaw, pitch = deg[..., 0], deg[..., 1]  # (T, 2)
    side = np.array([1.0, -1.0])  # +yaw is outward for the left eye, inward for the right
    out_deg, in_deg = np.maximum(yaw * side, 0), np.maximum(-yaw * side, 0)
    vals = {"Down": np.maximum(pitch, 0) / lim["down"], "Up": np.maximum(-pitch, 0) / lim["up"],
            "In": in_deg / lim["in"], "Out": out_deg / lim["out"]}
    res = np.zeros((len(deg), len(GAZE)))
    for j, name in enumerate(GAZE):
        direction = name[len("eyeLook"):-2]
        res[:, j] = vals[direction][:, 0 if name.endswith("_L") else 1]
    return np.clip(res, 0.0, 1.0)


def head_quaternions(head: np.ndarray) -> np.ndarray:
    """(T, 3) yaw/pitch/roll radians -> (T, 4) unit quaternions (x, y, z, w) of
    R = Ry(yaw) Rx(pitch) Rz(roll)."""
    h = np.asarray(head, np.float64) / 2
    def axis(i: int, a: np.ndarray) -> np.ndarray:
        q = np.zeros((len(a), 4))
        q[:, i], q[:, 3] = np.sin(a), np.cos(a)
        return q
    return _qmul(_qmul(axis(1, h[:, 0]), axis(0, h[:, 1])), axis(2, h[:, 2]))


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (T, 4) xyzw quaternions."""
    ax, ay, az, aw = a.T
    bx, by, bz, bw = b.T
    return np.stack([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz],
                    axis=1)


def quat_matrices(q: np.ndarray) -> np.ndarray:
    """(T, 4) xyzw unit quaternions -> (T, 3, 3) rotation matrices."""
    x, y, z, w = np.asarray(q, np.float64).T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], 1)


def control_weights(capture: Capture, max_deg: dict[str, float] | None = None) -> np.ndarray:
    """(T, K) ICT weights of a capture, with gaze from its eye rotations when it has them."""
    w = capture.weights.copy()
    if capture.eyes is not None:
        w[:, [_ICT_INDEX[n] for n in GAZE]] = gaze_weights(capture.eyes, max_deg)
    return w


def resample(capture: Capture, fps: float) -> Capture:
    """Linear resampling onto ``t0, t0 + 1/fps, ...`` up to the last capture time."""
    if not fps > 0:
        raise InputError(f"--fps must be positive, got {fps}")
    t = capture.times
    n = int(np.floor((t[-1] - t[0]) * fps + 1e-9)) + 1
    grid = t[0] + np.arange(n) / fps

    def interp(a: np.ndarray | None) -> np.ndarray | None:
        if a is None:
            return None
        flat = a.reshape(len(t), -1)
        return np.stack([np.interp(grid, t, flat[:, j]) for j in range(flat.shape[1])],
                        axis=1).reshape((n, *a.shape[1:]))

    return replace(capture, times=grid, weights=interp(capture.weights), head=interp(capture.head),
                   eyes=interp(capture.eyes))


def smooth(capture: Capture, sigma: float) -> Capture:
    """Gaussian temporal filter, sigma in frames (edges reflected); 0 returns the capture."""
    if sigma < 0:
        raise InputError(f"--smooth must be >= 0, got {sigma}")
    if sigma == 0 or capture.num_frames < 2:
        return capture
    from scipy.ndimage import gaussian_filter1d

    def f(a: np.ndarray | None) -> np.ndarray | None:
        return None if a is None else gaussian_filter1d(a, sigma, axis=0, mode="nearest")

    return replace(capture, weights=f(capture.weights), head=f(capture.head), eyes=f(capture.eyes))


def mesh_weight_matrix(names: list[str], weights: np.ndarray) -> tuple[np.ndarray, int]:
    """(T, K) ICT weights -> (T, M) weights of one mesh's targets; and how many are driven."""
    mix = target_mix(names)
    return weights @ mix.T, int(mix.any(axis=1).sum())


def target_mix(names: list[str] | tuple[str, ...]) -> np.ndarray:
    """(M, K) matrix taking ICT weights to the weights of targets with these names.

    A target named after an ICT control (any spelling, ``controls.to_ict_name``) or an ARKit
    shape follows its control; an ARKit ``browInnerUp``/``cheekPuff`` target (one shape for
    both halves, as ``toporig transfer`` writes) follows the mean of its two ICT halves;
    unknown names (and ``tongueOut``) get a zero row."""
    mix = np.zeros((len(names), len(ICT_NAMES)))
    for m, name in enumerate(names):
        ict = to_ict_name(name)
        src = (ict,) if ict is not None else (ict_sources(name) or ())
        for s in src:
            mix[m, _ICT_INDEX[s]] = 1.0 / len(src)
    return mix


def write_animation(rigged: str | os.PathLike, capture: Capture, out_path: str | os.PathLike,
                    *, fps: float | None = None, smooth_sigma: float = 0.0,
                    max_deg: dict[str, float] | None = None) -> dict[str, object]:
    """Write ``rigged`` + an animation driven by ``capture`` to ``out_path`` (GLB).

    Returns a summary: frames, duration_s, channels, driven targets, head (bool).

    Raises:
        InputError: the rig has no morph targets any capture column drives.
        ExportError: the output could not be written.
    """
    from toporig_cli.export.gltf_document import glb_bytes, input_document

    src, out = Path(rigged), Path(out_path)
    if out.suffix.lower() != ".glb":
        raise ExportError(f"{out}: the animated output is written as GLB; use a .glb name")
    if out.resolve() == src.resolve():
        raise ExportError(f"{out}: refusing to overwrite the input file")
    asset = load_asset(src)
    if asset.meta.get("gltf_json") is None:
        raise InputError(f"{src}: not a glTF/GLB (rig it first with `toporig rig`)")
    cap = resample(capture, fps) if fps else capture
    cap = smooth(cap, smooth_sigma)
    weights = control_weights(cap, max_deg)
    doc, builder = input_document(asset)
    nodes = doc.get("nodes", [])
    meshes = doc.get("meshes", [])
    times = cap.times.astype(np.float32)
    anim: dict = {"name": ANIMATION_NAME, "samplers": [], "channels": []}
    t_acc = builder.accessor(times, "SCALAR", target=None, minmax=True)
    sampler_of_mesh: dict[int, int] = {}
    driven_total = 0
    for ni, node in enumerate(nodes):
        mi = node.get("mesh")
        if mi is None:
            continue
        prims = meshes[mi].get("primitives", [])
        m = len(prims[0].get("targets") or []) if prims else 0
        if m == 0:
            continue
        if mi not in sampler_of_mesh:
            extras = meshes[mi].get("extras") if isinstance(meshes[mi].get("extras"), dict) else {}
            names = list(extras.get("targetNames") or [])[:m]
            names += [f"target_{i}" for i in range(len(names), m)]
            w, driven = mesh_weight_matrix(names, weights)
            driven_total += driven
            out_acc = builder.accessor(w.astype(np.float32).reshape(-1), "SCALAR", target=None)
            anim["samplers"].append({"input": t_acc, "output": out_acc,
                                     "interpolation": "LINEAR"})
            sampler_of_mesh[mi] = len(anim["samplers"]) - 1
        anim["channels"].append({"sampler": sampler_of_mesh[mi],
                                 "target": {"node": ni, "path": "weights"}})
    if driven_total == 0:
        raise InputError(f"{src}: no morph target is named after an ICT/ARKit control; nothing "
                         "for the capture to drive (rig it with `toporig rig`)")
    head = cap.head is not None and _add_head(doc, builder, asset, anim, t_acc, cap.head)
    doc.setdefault("animations", []).append(anim)
    blob = builder.blob()
    doc["buffers"] = [{"byteLength": len(blob)}]
    atomic_write_bytes(out, glb_bytes(doc, blob))
    return {"frames": cap.num_frames, "duration_s": float(cap.times[-1] - cap.times[0]),
            "channels": len(anim["channels"]), "driven_targets": driven_total, "head": head,
            "gaze_from_eyes": cap.eyes is not None}


def _add_head(doc: dict, builder: Any, asset: Asset, anim: dict, t_acc: int,
              head: np.ndarray) -> bool:
    """Wrap the default scene's roots in ``toporig_head`` and animate it; False if impossible."""
    scenes = doc.get("scenes") or []
    if not scenes:
        log.warning("no scene in the document: head rotation not animated")
        return False
    si = int(doc.get("scene", 0))
    roots = list(scenes[si].get("nodes") or [])
    if any(set(roots) & set(s.get("nodes") or []) for j, s in enumerate(scenes) if j != si):
        log.warning("root nodes shared by several scenes: head rotation not animated")
        return False
    pts = np.concatenate([p.world_positions() for p in asset.primitives])
    lo, hi = pts.min(0), pts.max(0)
    pivot = np.array([(lo[0] + hi[0]) / 2, lo[1], (lo[2] + hi[2]) / 2])
    q = head_quaternions(head)
    trans = pivot - quat_matrices(q) @ pivot
    doc.setdefault("nodes", []).append({"name": HEAD_NODE_NAME, "children": roots})
    ni = len(doc["nodes"]) - 1
    scenes[si]["nodes"] = [ni]
    for path, values, kind in (("rotation", q, "VEC4"), ("translation", trans, "VEC3")):
        acc = builder.accessor(values.astype(np.float32), kind, target=None)
        anim["samplers"].append({"input": t_acc, "output": acc, "interpolation": "LINEAR"})
        anim["channels"].append({"sampler": len(anim["samplers"]) - 1,
                                 "target": {"node": ni, "path": path}})
    return True
