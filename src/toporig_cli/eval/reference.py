"""Compare methods against reference rigs: glTF/GLB heads that already carry expression morph
targets, and a perceptual check of any rig with MediaPipe's blendshape classifier.

Dimension letters: V welded vertices, F triangles, K reference targets, C = 45 learned controls.

Target names are mapped automatically (``controls.to_ict_name``: ICT ``_L/_R`` or ARKit
``Left/Right`` spellings, any case; ARKit's ``browInnerUp``/``cheekPuff`` are the sum of the two
ICT sides). Names that map to nothing learned (unknown names, gaze, ``tongueOut``) are reported
and skipped. Each method rigs the reference's neutral; its prediction for each target is scored
with the §4.1 protocol against the reference's own target (raw, and after the best per-control
gain, which separates a right shape with another amplitude from a wrong shape).

Scale: head height 240 mm (extent of the welded neutral along its up axis), or for face-only
masks the outer-eye-corner distance (MediaPipe landmarks 33 and 263) taken as
``EYE_CORNER_MM``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from toporig_cli import controls as ctl
from toporig_cli.errors import InputError, LandmarkError, MeshFormatError, ToporigError
from toporig_cli.eval.baselines import Head, Method
from toporig_cli.eval.metrics import (HEAD_HEIGHT_MM, MASK_MM, MOVING_MASK_MM, best_gain,
                                      pair_errors, vertex_error_mm)
from toporig_cli.eval.protocol import MAP_CONTROLS, ErrorMap, face_focus

EYE_CORNER_MM = 90.0
"""Outer-eye-corner (exocanthion) distance of an average adult, used by ``--scale-by eyes``."""
OUTER_EYE_CORNERS = (33, 263)
DEAD_MM = 0.1
"""A target whose largest displacement is below this (mm at scale) counts as dead."""


@dataclass
class ReferenceRig:
    """A rigged reference on its welded neutral.

    Attributes:
        path: the file.
        vertices: (V, 3) float64 welded world neutral; faces: (F, 3) int64.
        names: (K,) the file's target names (those that map to learned controls).
        sources: (K,) tuples of ICT names whose predicted sum is compared with each target.
        deltas: (K, V, 3) float64 world displacements of the mapped targets.
        unknown: target names that map to no learned control, with the reason.
    """

    path: Path
    vertices: np.ndarray
    faces: np.ndarray
    names: tuple[str, ...]
    sources: tuple[tuple[str, ...], ...]
    deltas: np.ndarray
    unknown: list[tuple[str, str]] = field(default_factory=list)
    asset: object = None
    welded: object = None


def map_target_name(name: str) -> tuple[tuple[str, ...], str]:
    """A target name -> (ICT learned controls whose sum it is, "" ) or ((), reason)."""
    ict = ctl.to_ict_name(name)
    if ict is None:
        key = name.strip()
        arkit = {a.lower(): a for a in ctl.ARKIT_NAMES}.get(key.replace(" ", "").lower())
        if arkit is None:
            return (), "unknown name"
        srcs = ctl.arkit_sources(arkit)
        if not srcs:
            return (), "not predicted (no ICT control)"
        return tuple(srcs), ""
    if ict not in ctl.LEARNED:
        return (), "gaze (rigid, not learned)"
    return (ict,), ""


def read_targets(asset) -> tuple[list[str], list[np.ndarray]]:
    """Per glTF target name, per primitive (N_p, 3) world-space POSITION deltas (zeros where a
    primitive lacks it). Names come from ``mesh.extras.targetNames`` (else ``target_<i>``)."""
    from toporig_cli.io.gltf import read_accessor

    doc = (asset.meta or {}).get("gltf_json")
    buffers = (asset.meta or {}).get("gltf_buffers")
    if doc is None:
        raise InputError(f"{asset.path}: a reference rig must be glTF/GLB with morph targets")
    names: list[str] = []
    per_prim: list[dict[str, np.ndarray]] = []
    for p in asset.primitives:
        mesh = doc["meshes"][p.mesh_index]
        prim = mesh["primitives"][p.primitive_index]
        tnames = (mesh.get("extras") or {}).get("targetNames") or []
        got = {}
        for i, t in enumerate(prim.get("targets") or []):
            name = tnames[i] if i < len(tnames) else f"target_{i}"
            if "POSITION" not in t:
                continue
            d = read_accessor(doc, buffers, t["POSITION"], asset.path)
            if d.shape != p.positions.shape:
                raise MeshFormatError(f"{asset.path}: target {name!r} of mesh {p.mesh_index} has "
                                      f"{len(d)} deltas for {len(p.positions)} vertices")
            got[name] = d @ p.world[:3, :3].T
            if name not in names:
                names.append(name)
        per_prim.append(got)
    out = [[g.get(n, np.zeros((len(p.positions), 3))) for p, g in zip(asset.primitives, per_prim)]
           for n in names]
    return names, out


def load_reference(path: str | Path) -> ReferenceRig:
    """Read a rigged GLB/glTF, weld it and map its target names."""
    from toporig_cli.core.weld import weld
    from toporig_cli.io import load_asset

    path = Path(path)
    asset = load_asset(path)
    names, per_target = read_targets(asset)
    if not names:
        raise InputError(f"{path}: no morph targets to compare against")
    welded = weld(asset)
    keep, sources, deltas, unknown = [], [], [], []
    for n, prims in zip(names, per_target):
        srcs, why = map_target_name(n)
        if not srcs:
            unknown.append((n, why))
            continue
        d = np.zeros((len(welded.vertices), 3))
        for m, dp in zip(welded.corner_maps, prims):
            d[m] = dp
        keep.append(n)
        sources.append(srcs)
        deltas.append(d)
    if not keep:
        raise InputError(f"{path}: none of the {len(names)} target names maps to a learned "
                         f"control ({', '.join(n for n, _ in unknown[:8])})")
    return ReferenceRig(path=path, vertices=welded.vertices, faces=welded.faces,
                        names=tuple(keep), sources=tuple(sources), deltas=np.stack(deltas),
                        unknown=unknown, asset=asset, welded=welded)


def up_extent(vertices: np.ndarray, up: np.ndarray) -> float:
    """Extent of (V, 3) vertices along the unit ``up`` axis (the protocol's head height)."""
    u = np.asarray(up, np.float64) / np.linalg.norm(up)
    h = np.asarray(vertices, np.float64) @ u
    return float(h.max() - h.min())


def reference_scale(rig: ReferenceRig, up: np.ndarray, landmarks: np.ndarray | None,
                    scale_by: str = "height") -> float:
    """mm per reference unit: 240 mm head height, or ``EYE_CORNER_MM`` outer-eye-corner width."""
    if scale_by == "height":
        return HEAD_HEIGHT_MM / up_extent(rig.vertices, up)
    if scale_by == "eyes":
        if landmarks is None or not np.isfinite(landmarks[list(OUTER_EYE_CORNERS)]).all():
            raise LandmarkError(f"{rig.path}: --scale-by eyes needs the outer eye corners "
                                "(landmarks 33, 263)")
        a, b = landmarks[list(OUTER_EYE_CORNERS)]
        return EYE_CORNER_MM / float(np.linalg.norm(a - b))
    raise InputError(f"--scale-by must be 'height' or 'eyes', got {scale_by!r}")


def head_of(rig: ReferenceRig, up: np.ndarray | None = None, forward: np.ndarray | None = None,
            detect: bool = True) -> tuple[Head, str]:
    """The reference's neutral as a method input, with detected landmarks when possible.

    Returns (head, note); without a face the head has no landmarks and the note says why.
    """
    note = ""
    lm = None
    if detect:
        try:
            from toporig_cli.landmarks.pipeline import detect_asset_landmarks

            det = detect_asset_landmarks(rig.asset, rig.welded, up=up, forward=forward)
            lm, up, forward = det.landmarks.points, det.landmarks.up, det.landmarks.forward
        except LandmarkError as exc:
            note = f"no landmarks ({exc})"
    up = np.array([0.0, 1.0, 0.0]) if up is None else np.asarray(up, np.float64)
    forward = np.array([0.0, 0.0, 1.0]) if forward is None else np.asarray(forward, np.float64)
    return Head(rig.vertices, rig.faces, lm, up, forward, rig.path.name), note


def predicted_targets(pred: np.ndarray, rig: ReferenceRig) -> np.ndarray:
    """(K, V, 3): for each reference target the sum of its source controls' rows of ``pred``
    (C, V, 3) (rows in ``controls.LEARNED`` order)."""
    idx = {n: i for i, n in enumerate(ctl.LEARNED)}
    return np.stack([sum(pred[idx[s]] for s in srcs) for srcs in rig.sources])


def compare_targets(pred: np.ndarray, rig: ReferenceRig, scale_mm: float) -> list[dict]:
    """Per target: raw and best-gain MAE/Q95 (mm) on both masks. pred: (K, V, 3) per target."""
    rows = []
    for k, name in enumerate(rig.names):
        ref = rig.deltas[k]
        g = best_gain(pred[k], ref, scale_mm)
        raw = pair_errors(pred[k], ref, scale_mm)
        gained = pair_errors(g * pred[k], ref, scale_mm)
        row = {"target": name, "controls": "+".join(rig.sources[k]), "gain": g}
        for tag, errs in (("", raw), ("gain_", gained)):
            for mk, e in zip(("0.01mm", "1mm"), errs):
                row[f"{tag}mae_{mk}"] = e.mae
                row[f"{tag}q95_{mk}"] = e.q95
        row["pairs_0.01mm"], row["pairs_1mm"] = raw[0].count, raw[1].count
        rows.append(row)
    return rows


def mean_row(rows: list[dict]) -> dict:
    """Equal-weight mean over targets of every numeric column (NaN-skipping)."""
    out: dict = {"target": "mean", "controls": ""}
    for k in rows[0]:
        if k in ("target", "controls"):
            continue
        vals = np.array([r[k] for r in rows], np.float64)
        ok = np.isfinite(vals)
        out[k] = float(vals[ok].mean()) if ok.any() else float("nan")
    return out


# --- perceptual check with MediaPipe's blendshape classifier -------------------------------

def semantic_check(vertices: np.ndarray, faces: np.ndarray, up: np.ndarray, forward: np.ndarray,
                   targets: dict[str, np.ndarray], scale_mm: float = 1.0,
                   size: int = 512) -> dict:
    """``toporig check``'s rule (``eval.check``) on a reference's neutral and targets, framed
    on the whole mesh; a target moving less than ``DEAD_MM`` is dead.

    Args:
        vertices: (V, 3) neutral; faces: (F, 3); up, forward: (3,) head frame.
        targets: name (ICT or ARKit) -> (V, 3) displacement.
        scale_mm: mm per unit.
    Returns:
        {"rows": [{target, category, rise, rank, top1, top3, swap, dead, pass, note}] for the
        checkable targets, "score": share passing, "unseen": targets not checkable,
        "face": False when the classifier finds no face on the neutral}.
    """
    from toporig_cli.eval.check import check_targets
    from toporig_cli.landmarks.camera import frame_mesh

    cam = frame_mesh(vertices, up, forward, width=size, height=size)
    names = list(targets)
    deltas = np.stack([targets[n] for n in names]) if names else np.zeros((0,) + vertices.shape)
    checks = check_targets(vertices, faces, names, deltas, cam, 1.0 / scale_mm, DEAD_MM)
    if checks is None:
        return {"rows": [], "score": float("nan"), "unseen": sorted(targets), "face": False}
    rows = [{"target": c.control, "category": c.category,
             "rise": float("nan") if c.rise is None else c.rise, "rank": c.rank,
             "top1": c.rank == 1, "top3": c.rank is not None and c.rank <= 3,
             "swap": c.status == "swap", "dead": c.status == "dead", "pass": c.passed,
             "note": "no face on the target render" if c.status == "no face" else ""}
            for c in checks if c.status != "not checkable"]
    score = float(np.mean([r["pass"] for r in rows])) if rows else float("nan")
    return {"rows": rows, "score": score, "face": True,
            "unseen": [c.control for c in checks if c.status == "not checkable"]}


# --- one reference, all methods ------------------------------------------------------------

@dataclass
class ReferenceResult:
    """Everything measured on one reference rig."""

    path: str
    scale_mm: float
    scale_by: str
    note: str
    unknown: list[tuple[str, str]]
    per_method: dict[str, list[dict]]  # method -> per-target rows (+ a final mean row)
    seconds: dict[str, float]
    failures: dict[str, str]
    semantic: dict[str, dict]  # "reference" and each method -> semantic_check output
    maps: list[ErrorMap]


def evaluate_reference(rig: ReferenceRig, methods: list[Method], *, scale_by: str = "height",
                       up: np.ndarray | None = None, forward: np.ndarray | None = None,
                       semantic: bool = True, map_controls: tuple[str, ...] = MAP_CONTROLS
                       ) -> ReferenceResult:
    """Rig the reference's neutral with every method and score each prediction per target."""
    need_lm = any(m.needs_landmarks or m.name == "toporig" for m in methods) or scale_by == "eyes"
    head, note = head_of(rig, up, forward, detect=need_lm or semantic)
    scale = reference_scale(rig, head.up, head.landmarks, scale_by)
    per_method, seconds, failures, preds = {}, {}, {}, {}
    for m in methods:
        t0 = time.perf_counter()
        try:
            pred = predicted_targets(m.predict(head, ctl.LEARNED), rig)
        except ToporigError as exc:
            failures[m.name] = str(exc)
            continue
        seconds[m.name] = time.perf_counter() - t0
        rows = compare_targets(pred, rig, scale)
        per_method[m.name] = rows + [mean_row(rows)]
        preds[m.name] = pred
    sem: dict[str, dict] = {}
    if semantic:
        sem["reference"] = semantic_check(head.vertices, head.faces, head.up, head.forward,
                                          dict(zip(rig.names, rig.deltas)), scale)
        for name, pred in preds.items():
            if name != "zero":
                sem[name] = semantic_check(head.vertices, head.faces, head.up, head.forward,
                                           dict(zip(rig.names, pred)), scale)
    maps = []
    wanted = [n for n in rig.names if ctl.to_ict_name(n) in map_controls] or list(rig.names[:4])
    for n in wanted[:4]:
        k = rig.names.index(n)
        em = ErrorMap(rig.path.stem, "reference", n, head.vertices, head.faces, head.up,
                      head.forward, np.linalg.norm(rig.deltas[k], axis=1) * scale,
                      focus=face_focus(head.landmarks))
        for name, pred in preds.items():
            if name == "zero":
                continue
            em.errors[f"{name} |d|"] = np.linalg.norm(pred[k], axis=1) * scale
            em.errors[f"{name} error"] = vertex_error_mm(pred[k], rig.deltas[k], scale)
        maps.append(em)
    return ReferenceResult(str(rig.path), scale, scale_by, note, rig.unknown, per_method,
                           seconds, failures, sem, maps)


def reference_markdown(results: list[ReferenceResult]) -> str:
    """Per-target tables (raw and best-gain errors, both masks) and the mean, per reference."""
    lines = ["# TopoRig evaluation against reference rigs", "",
             f"Masks: reference displacement > {MASK_MM} mm and > {MOVING_MASK_MM} mm. "
             "'gain' = best per-target scalar; 'after gain' errors use it.", ""]
    for r in results:
        lines += [f"## {r.path}", "", f"Scale: {r.scale_mm:.4g} mm per unit ({r.scale_by}). "
                  + (r.note or ""), ""]
        if r.unknown:
            lines += ["Unmapped targets: " + ", ".join(f"`{n}` ({why})" for n, why in r.unknown),
                      ""]
        for m, rows in r.per_method.items():
            lines += [f"### {m} ({r.seconds.get(m, float('nan')):.2f} s)", "",
                      "| target | MAE | Q95 | MAE >1mm | Q95 >1mm | gain | MAE after gain | "
                      "Q95 after gain |", "|---|---|---|---|---|---|---|---|"]
            for x in rows:
                lines.append(f"| {x['target']} | {x['mae_0.01mm']:.3f} | {x['q95_0.01mm']:.3f} | "
                             f"{x['mae_1mm']:.3f} | {x['q95_1mm']:.3f} | {x['gain']:.2f} | "
                             f"{x['gain_mae_0.01mm']:.3f} | {x['gain_q95_0.01mm']:.3f} |")
            lines.append("")
        for m, err in r.failures.items():
            lines.append(f"- {m} failed: {err}")
        for m, s in r.semantic.items():
            fails = [x["target"] for x in s["rows"] if not x["pass"]]
            lines.append(f"- perceptual check, {m}: score {s['score']:.2f} over {len(s['rows'])} "
                         f"targets" + (f"; failing: {', '.join(fails)}" if fails else "")
                         + (f"; unseen by the classifier: {', '.join(s['unseen'])}"
                            if s["unseen"] else "") + ("" if s["face"] else "; no face found"))
        lines.append("")
    return "\n".join(lines) + "\n"


def summarize_pairs(rows: list[dict], key: str) -> float:
    """Mean of one column over target rows (excluding the mean row)."""
    vals = [x[key] for x in rows if x["target"] != "mean"]
    return float(np.nanmean(vals)) if vals else float("nan")


__all__ = ["EYE_CORNER_MM", "ReferenceResult", "ReferenceRig", "compare_targets",
           "evaluate_reference", "load_reference", "map_target_name", "reference_markdown",
           "semantic_check", "summarize_pairs"]
