"""The whole rig of one head: landmarks -> prior (+ residual) -> rigid eyes and mouth -> named
targets (``export.rig_run`` writes and validates it).

Dimension letters: V welded vertices, F welded faces, K output targets, L = 478 landmarks.

Stages (each timed into ``RigResult.timings``):

1. ``weld``: the welded world-space view (``core.weld``); everything below runs on it and the
   result scatters back to the input's primitives, so split copies move identically.
2. ``landmarks``: MediaPipe detection (``landmarks.pipeline``), refined by the template fitted
   onto the surface everywhere but the irises (``prior.refine``), or a user file
   re-anchored onto the welded surface by closest point (``landmarks.user_file``).
3. ``eyes``: eye components and sphere fits, inserted eyeballs where an eye is fused, missing or
   an empty socket (``rig.eyes.find_eyes``, ``rig.eyeball``), shrunk or set back until no point
   of it shows in front of the skin at neutral (``rig.cavity``), or left out.
4. ``mouth_detect``: the input's own teeth/tongue/mouth bag (``rig.mouth.find_oral_geometry``).
5. ``prior`` (+ ``features``, ``network``): the 45 expression controls. The default model
   (``--model toporig``) carries the bundled template's expressions onto the welded mesh at
   full resolution (``prior.expressions``), adds the trained template-space correction
   (``model.correction``) and the corrective network's residual (skipped while the residual is
   untrained). ``--model paper`` runs the paper's network alone, AU-chunked.
6. ``post``: eye vertices get zero learned motion (rigid under every non-gaze control, and the
   network's eye motion is suppressed for gaze, App. C); a blink draws its eyeball back
   rigidly by about as little as takes the lid's straight path out of it, and what is left of
   the lid inside is pushed out (``rig.blinks.hold_eyes``); a blink that, so held, still leaves
   its eye showing gets its upper lid turned down over the eye from neutral and is held again
   (``rig.lid_shut``); gaze = rigid rotations about each
   sphere centre plus, with ``gaze_mode="follow"``, the lids: ICT's eyeLook skin motion carried
   by the prior, scaled to the applied angle and kept out of the turned eyeball
   (``rig.lid_follow``); the lower jaw's rigid motion per control is the Kabsch fit of the
   chin and lower-lip landmarks (only the 4 jaw controls move teeth, ``rig.mouth.JAW_CONTROLS``);
   the input's oral parts and every inserted part move by it, weighted by their jaw weight.
7. ``names`` (``rig.assemble``): ICT order and names, or Apple's 52 ARKit names (browInnerUp
   and cheekPuff are L + R sums, tongueOut moves the tongue forward out of the mouth); then
   every group of sliver edges takes one motion in every target (``rig.slivers``).

Inner mouth policy: with no oral geometry in the input, the procedural mouth is inserted
(``--no-mouth`` turns that off). With oral geometry, it is kept and jaw-coupled. With
``replace_mouth``, ours is inserted as well, and the input's parts still follow the jaw (their
arrays must stay byte-identical, so they cannot be deleted; hide them in your DCC tool if they
overlap ours).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from toporig_cli.controls import ARKIT_NAMES, GAZE, ICT_NAMES, LEARNED, arkit_sources
from toporig_cli.core.asset import Asset
from toporig_cli.core.memory import check_rig_memory
from toporig_cli.core.weld import WeldedMesh, weld
from toporig_cli.errors import InputError, LandmarkError
from toporig_cli.landmarks.schema import LandmarkSet
from toporig_cli.landmarks.user_file import landmarks_from_file
from toporig_cli.rig.targets import ExtraPrimitive, RigResult

if TYPE_CHECKING:
    from toporig_cli.model.bundled import PriorOnly
    from toporig_cli.model.network import TopoRigNet
    from toporig_cli.rig.assemble import HeadParts, JawMotion
    from toporig_cli.rig.eyes import Eye
    from toporig_cli.rig.mouth import OralParts

log = logging.getLogger(__name__)


@dataclass
class RigOptions:
    """What ``rig_asset`` makes (the CLI's flags; defaults are the CLI's defaults).

    Attributes:
        names: "ict" (53 targets, ICT names) or "arkit" (Apple's 52).
        gaze: add the 8 eyeLook targets (rigid eyeball rotation).
        mouth: insert the procedural inner mouth when the input has none.
        replace_mouth: insert ours even when the input has oral geometry.
        controls: ICT names to keep (None: all); with "arkit" an ARKit shape is written when
            any of its sources is kept.
        gaze_max_deg: {"up", "down", "in", "out"} -> degrees (None: ``gaze.DEFAULT_GAZE_MAX_DEG``).
        landmarks_path: a landmarks JSON (``toporig-landmarks/1`` or a 478 x 3 list) to use
            instead of detection.
        up, forward: (3,) head axes, when known (skips the orientation search).
        device: torch device for the network.
        chunk: controls decoded per network call (None: from the vertex count).
        model: "toporig" (the correspondence prior corrected by the network's residual) or
            "paper" (the paper's network alone); picks the bundled weights when none are given.
        gaze_mode: "follow" (the lids ride with the eyeballs: ICT's eyeLook skin motion from
            the prior, ``rig.lid_follow``) or "rigid" (eyeballs only, for users who drive their
            own lids; the paper model is always rigid).
        jobs: rigs running side by side (a ``--jobs`` batch); each is held to its share of the
            free memory (``core.memory``).
    """

    names: str = "ict"
    gaze: bool = True
    mouth: bool = True
    replace_mouth: bool = False
    controls: tuple[str, ...] | None = None
    gaze_max_deg: dict[str, float] | None = None
    landmarks_path: Path | None = None
    up: np.ndarray | None = None
    forward: np.ndarray | None = None
    device: str = "cpu"
    chunk: int | None = None
    model: str = "toporig"
    gaze_mode: str = "follow"
    jobs: int = 1


class _Timer:
    """Wall seconds and process CPU seconds (all threads) per stage; CPU time says what a stage
    costs when other jobs share the machine."""

    def __init__(self) -> None:
        self.timings: dict[str, float] = {}
        self.cpu: dict[str, float] = {}

    @contextmanager
    def __call__(self, stage: str) -> Iterator[None]:
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            yield
        finally:
            self.timings[stage] = self.timings.get(stage, 0.0) + time.perf_counter() - t0
            self.cpu[stage] = self.cpu.get(stage, 0.0) + time.process_time() - c0


# ---------------------------------------------------------------------------------------------
# Target names.


def output_plan(opts: RigOptions) -> tuple[tuple[str, ...], list[tuple[str, ...]]]:
    """Output names and, per name, the ICT controls summed into it (() = tongueOut)."""
    keep = set(opts.controls) if opts.controls is not None else set(ICT_NAMES)
    if not opts.gaze:
        keep -= set(GAZE)
    if opts.names == "ict":
        names = tuple(n for n in ICT_NAMES if n in keep)
        return names, [(n,) for n in names]
    if opts.names != "arkit":
        raise InputError(f"--names must be ict or arkit, got {opts.names!r}")
    names, sources = [], []
    for a in ARKIT_NAMES:
        src = arkit_sources(a)
        if src and not (set(src) & keep):
            continue
        if not src and opts.controls is not None and a not in opts.controls:
            continue
        names.append(a)
        sources.append(tuple(s for s in src if s in keep))
    return tuple(names), sources


# ---------------------------------------------------------------------------------------------
# The rig.


def rig_asset(asset: Asset, net: TopoRigNet | PriorOnly | str | Path | None = None,
              options: RigOptions | None = None, *, meta: dict | None = None,
              welded: WeldedMesh | None = None,
              landmarks: LandmarkSet | None = None) -> RigResult:
    """Rig one loaded asset (see the module docstring for the stages).

    Args:
        asset: from ``io.load_asset``.
        net: the network (``model.checkpoint.load_weights``) on ``options.device``, or
            ``model.bundled.PriorOnly``, or a weights path, or None for the bundled weights
            (``load_rigger``: without torch when their residual is zero).
        options: ``RigOptions``.
        meta: the weights' sidecar (for ``train_config.fourier``) when ``net`` is a network.
        welded, landmarks: reuse precomputed ones.
    Returns:
        RigResult with (K, V, 3) welded deltas, the added parts, the welded mesh and the
        landmarks. Raises LandmarkError when no face is found, WeightsError for bad weights.
    """
    from toporig_cli.rig import mouth as mo
    from toporig_cli.rig.assemble import HeadParts, assemble_targets
    from toporig_cli.rig.blinks import hold_eyes
    from toporig_cli.rig.lid_follow import still_ids_of
    from toporig_cli.rig.slivers import sliver_groups, tie_slivers

    opts = options or RigOptions()
    if net is None or isinstance(net, (str, Path)):
        from toporig_cli.model.bundled import load_rigger

        net, meta = load_rigger(Path(net) if net is not None else None, opts.device,
                                opts.model)
    timer = _Timer()
    info: dict = {}
    names, sources = output_plan(opts)
    with timer("weld"):
        mesh = welded if welded is not None else weld(asset)
    check_rig_memory(len(mesh.vertices), asset.path.name, share=opts.jobs)
    with timer("landmarks"):
        lm = _landmarks(asset, mesh, landmarks, opts, info)
    with timer("eyes"):
        eyes, eye_ids = _eyes(asset, mesh, lm, info)
    with timer("mouth_detect"):
        oral, oral_ids, oral_weight = _oral(asset, mesh, lm, eyes, eye_ids)

    controls = sorted({s for src in sources for s in src if s in LEARNED}, key=ICT_NAMES.index)
    if net.corrective:
        learned, gaze_skin = _corrected(net, meta, mesh, lm, controls, opts, timer, info,
                                        eyes)
    else:
        learned, gaze_skin = _paper(net, meta, mesh, lm, controls, opts, timer), {}

    with timer("post"):
        parts = HeadParts(eyes, eye_ids, oral, oral_ids, [])
        mouth_in = learned.copy()  # the mouth's own copy: the eyes' hold rewrites the blinks
        if eyes:
            mouth_in[:, still_ids_of(eyes, None)] = 0.0  # as the hold leaves every row
        with ThreadPoolExecutor(max_workers=2) as pool:  # both mostly cast rays: 2 cores
            mouth = pool.submit(_jaw_and_mouth, asset, parts, mesh, lm, mouth_in, controls,
                                oral_weight, opts, info)
            held = hold_eyes(learned, controls, eyes, mesh.vertices, mesh.faces, oral_ids,
                             (lm.up, lm.forward))
            jaw, parts.mouth_parts = mouth.result()
        del mouth_in
        recess = held.recess
        for e_i, shift in recess.values():
            info["eyes"][e_i]["blink_recess"] = float(np.linalg.norm(shift) / eyes[e_i].radius)
        for name, share in held.rebuilt.items():
            e_i = next(i for i, e in enumerate(eyes) if e.suffix == name[-2:])
            info["eyes"][e_i]["blink_rebuilt_open"] = round(share, 3)
        if len(oral_ids):
            learned[:, oral_ids] = mo.rigid_deltas(mesh.vertices[oral_ids], jaw.rotations,
                                                   jaw.translations, oral_weight
                                                   ).astype(np.float32)
        targets = assemble_targets(names, sources, learned, controls, jaw, recess, parts, mesh,
                                   lm, gaze_skin, opts.gaze_max_deg, info)
        tie_slivers(targets.deltas, sliver_groups(
            mesh.vertices, mesh.faces, np.concatenate([np.asarray(eye_ids, np.int64),
                                                       np.asarray(oral_ids, np.int64)])))
    del learned
    result = RigResult(names=names, controls=tuple(s[0] if s else n for n, s in
                                                   zip(names, sources)),
                       deltas=targets.deltas, extras=targets.extras, eye_vertices=eye_ids,
                       oral_vertices=oral_ids.astype(np.int64),
                       jaw_rotations=targets.jaw_rotations,
                       jaw_translations=targets.jaw_translations, timings=timer.timings,
                       info=info, welded=mesh, landmarks=lm)
    result.info["cpu_s"] = {k: round(v, 3) for k, v in timer.cpu.items()}
    return result


def _landmarks(asset: Asset, mesh: WeldedMesh, given: LandmarkSet | None, opts: RigOptions,
               info: dict) -> LandmarkSet:
    """The given landmarks, else the user's file re-anchored on the welded surface, else
    detected; ``info`` records which and how many were found."""
    from toporig_cli.prior.refine import detect_refined

    if given is not None:
        lm = given
        info["landmarks"] = "given"
    elif opts.landmarks_path is not None:
        lm = landmarks_from_file(Path(opts.landmarks_path), mesh, opts.up, opts.forward)
        info["landmarks"] = f"file {opts.landmarks_path}"
    else:
        lm = detect_refined(asset, mesh, up=opts.up, forward=opts.forward).landmarks
        info["landmarks"] = "detected"
    info["landmarks_found"] = int(lm.valid.sum())
    return lm


def _eyes(asset: Asset, mesh: WeldedMesh, lm: LandmarkSet, info: dict
          ) -> tuple[list[Eye], np.ndarray]:
    """The head's eyes, with eyeballs inserted where needed (``rig.eyes.find_eyes``; found
    even without gaze targets: they must stay rigid), and all their welded vertices; recorded
    in ``info["eyes"]``."""
    from toporig_cli.landmarks.pipeline import asset_shading
    from toporig_cli.rig.eyes import find_eyes, source_iris_colors

    eyes: list = []
    try:
        colors = source_iris_colors(asset_shading(asset, mesh), mesh.faces, lm)
        eyes = find_eyes(mesh, lm, source_colors=colors)
    except LandmarkError as exc:
        log.warning("%s: no eyes: %s", asset.path, exc)
    eye_ids = (np.unique(np.concatenate([e.vertices for e in eyes])).astype(np.int64)
               if eyes else np.zeros(0, np.int64))
    info["eyes"] = [{"side": e.side, "inserted": bool(e.fused), "radius": float(e.radius),
                     "center": [float(c) for c in e.center],
                     "vertices": int(len(e.vertices)), "fit_rms": float(e.fit_rms),
                     "extras": [x.name for x in e.extras]} for e in eyes]
    return eyes, eye_ids


def _oral(asset: Asset, mesh: WeldedMesh, lm: LandmarkSet, eyes: list[Eye],
          eye_ids: np.ndarray) -> tuple[OralParts | None, np.ndarray, np.ndarray]:
    """The input's own teeth, tongue and mouth bag (``rig.mouth.find_oral_geometry``), or
    None: (the parts, their welded vertices outside the eyes, those vertices' jaw weights)."""
    from toporig_cli.rig import mouth as mo

    none = (None, np.zeros(0, np.int64), np.zeros(0))
    try:
        oral = mo.find_oral_geometry(mesh, lm,
                                     exclude_components=tuple(int(c) for e in eyes
                                                              for c in e.components))
    except LandmarkError as exc:
        log.warning("%s: no mouth landmarks: %s", asset.path, exc)
        return none
    if oral is None:
        return none
    keep = ~np.isin(oral.vertices, eye_ids)
    return oral, oral.vertices[keep], oral.jaw_weight[keep]


def _jaw_motion(asset: Asset, mesh: WeldedMesh, lm: LandmarkSet, learned: np.ndarray,
                controls: list[str], oral_ids: np.ndarray) -> JawMotion:
    """The lower jaw's rigid motion under each learned control: the Kabsch fit of the chin and
    lower-lip landmarks the control moves (identity where they cannot be found)."""
    from toporig_cli.rig import mouth as mo
    from toporig_cli.rig.assemble import JawMotion

    try:
        if not controls:
            raise LandmarkError("no learned controls")
        neutral_jaw = mo.jaw_landmark_points(mesh.vertices, mesh.faces, lm,
                                             exclude_vertices=oral_ids)
        moved_jaw = mo.jaw_landmark_points(mesh.vertices, mesh.faces, lm, deltas=learned,
                                           exclude_vertices=oral_ids)
        tt = mo.teeth_targets(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)),
                              neutral_jaw, moved_jaw, controls=list(controls))
        return JawMotion(tt.rotations, tt.translations)
    except LandmarkError as exc:
        if controls:
            log.warning("%s: jaw coupling off: %s", asset.path, exc)
        return JawMotion(np.tile(np.eye(3), (len(controls), 1, 1)), np.zeros((len(controls), 3)))


def _jaw_and_mouth(asset: Asset, parts: HeadParts, mesh: WeldedMesh, lm: LandmarkSet,
                   learned: np.ndarray, controls: list[str], oral_weight: np.ndarray,
                   opts: RigOptions, info: dict) -> tuple[JawMotion, list[ExtraPrimitive]]:
    """The jaw's rigid motion (``_jaw_motion``) and the inner mouth posed by it
    (``_inner_mouth``), from ``learned`` with the input's oral parts moved rigidly (in place).
    Runs beside the eyes' hold, which touches only the lids and eyes these do not read."""
    from toporig_cli.rig import mouth as mo

    jaw = _jaw_motion(asset, mesh, lm, learned, controls, parts.oral_ids)
    if len(parts.oral_ids):
        learned[:, parts.oral_ids] = mo.rigid_deltas(mesh.vertices[parts.oral_ids],
                                                     jaw.rotations, jaw.translations,
                                                     oral_weight).astype(np.float32)
    return jaw, _inner_mouth(asset, parts, mesh, lm, learned, controls, jaw, opts, info)


def _inner_mouth(asset: Asset, parts: HeadParts, mesh: WeldedMesh, lm: LandmarkSet,
                 learned: np.ndarray, controls: list[str], jaw: JawMotion, opts: RigOptions,
                 info: dict) -> list[ExtraPrimitive]:
    """The procedural inner mouth (``rig.procedural_mouth``), posed by the jaw controls, when
    the input has none (or with ``replace_mouth``); ``info["mouth"]`` says what was done."""
    from toporig_cli.rig import mouth as mo
    from toporig_cli.rig.procedural_mouth import build_inner_mouth

    row = {c: i for i, c in enumerate(controls)}
    mouth_parts: list[ExtraPrimitive] = []
    info["mouth"] = "kept" if parts.has_oral else "none"
    if (opts.mouth and not parts.has_oral) or opts.replace_mouth:
        try:
            mouth_parts = build_inner_mouth(
                lm, lm.up, lm.forward, skin=mesh,
                jaw_poses=[(learned[row[c]], jaw.rotations[row[c]], jaw.translations[row[c]])
                           for c in mo.JAW_CONTROLS if c in row])
            info["mouth"] = "inserted" + (" (input's kept, jaw-coupled)" if parts.has_oral
                                          else "")
        except LandmarkError as exc:
            log.warning("%s: no inner mouth: %s", asset.path, exc)
            if "not inserted" in str(exc):
                info["mouth"] = "not inserted (no room behind the lips)"
    if parts.has_oral:
        info["oral_parts"] = {k: int(len(getattr(parts.oral, k))) for k in
                              ("upper_teeth", "lower_teeth", "tongue", "bag", "mixed")}
    return mouth_parts


def _corrected(net: TopoRigNet | PriorOnly, meta: dict | None, mesh: WeldedMesh, lm: LandmarkSet,
               controls: list[str], opts: RigOptions, timer: _Timer, info: dict,
               eyes: list[Eye]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The default model: the correspondence prior (stage ``prior``; blinks lengthened for wide
    eyes only where ``eyes`` cannot have their lids turned shut, ``rig.lid_shut``), plus the
    bundled template-space correction (``model.correction``) and the network's residual (stage
    ``network``; skipped when the residual is untrained). Returns the (K, V, 3) learned deltas
    and the prior's skin motion of the gaze controls."""
    from toporig_cli.model.correction import corrected_deltas, load_correction
    from toporig_cli.prior.expressions import transfer_expressions
    from toporig_cli.rig.lid_shut import prior_config

    gaze = [g for g in GAZE if opts.gaze and opts.gaze_mode == "follow"]
    with timer("prior"):
        prior = transfer_expressions(mesh.vertices, mesh.faces, lm.points,
                                     tuple(controls) + tuple(gaze),
                                     config=prior_config(eyes))
        k = len(controls)
        learned = corrected_deltas(prior)[:k]
    parts = ["prior"] + (["correction"] if load_correction() is not None else []) \
        + ([] if net.residual_is_zero() else ["residual"])
    info["model"] = " + ".join(parts)
    if k and not net.residual_is_zero():
        from toporig_cli.model.inputs import mesh_inputs
        from toporig_cli.rig.predict import correct_prior, fourier_from_meta

        with timer("features"):
            inputs = mesh_inputs(mesh.vertices, mesh.faces, lm.points, lm.up, lm.forward)
        with timer("network"):
            learned = correct_prior(net, inputs, learned, prior.confidence, controls,
                                    device=opts.device, chunk=opts.chunk,
                                    fourier=fourier_from_meta(meta or {}))
    return learned, {g: prior.deltas[k + i] for i, g in enumerate(gaze)}


def _paper(net: TopoRigNet, meta: dict | None, mesh: WeldedMesh, lm: LandmarkSet,
           controls: list[str], opts: RigOptions, timer: _Timer) -> np.ndarray:
    """The paper's network (``--model paper``): displacements predicted outright."""
    from toporig_cli.model.inputs import mesh_inputs
    from toporig_cli.rig.predict import fourier_from_meta, predict_displacements

    with timer("features"):
        inputs = mesh_inputs(mesh.vertices, mesh.faces, lm.points, lm.up, lm.forward)
    with timer("network"):
        return predict_displacements(net, mesh.vertices, mesh.faces, lm.points, lm.up,
                                     lm.forward, controls, chunk_vertices=opts.chunk,
                                     device=opts.device, fourier=fourier_from_meta(meta or {}),
                                     inputs=inputs)
