"""The named targets of a rig: each output name's deltas from the controls it sums.

Dimension letters: K output targets, V welded vertices, C learned controls the rig ran, N
vertices of one added part.

A name's deltas (``assemble_targets``) are the sum over its source controls of:

- a learned control: its skin deltas (eyes held still, ``rig.blinks.hold_eyes``), its
  blink's eyeball recess (the eye and its added parts, rigidly), and every inserted mouth part
  moved by the control's lower-jaw motion (the mouth bag blended toward the lips it is tucked
  behind, ``rig.mouth.skin_follow``);
- a gaze control: the rigid eyeball rotation (the welded eye and its added parts) plus, in
  "follow" mode, the lids' skin motion (``rig.lid_follow.lid_follow_targets``);
- ``tongueOut`` (no source control): the inserted tongue, else the input's own, moved forward
  out of the mouth (``rig.mouth.tongue_out_target``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from toporig_cli.controls import GAZE
from toporig_cli.core.weld import WeldedMesh
from toporig_cli.landmarks.schema import LandmarkSet
from toporig_cli.rig import gaze as gz
from toporig_cli.rig import mouth as mo
from toporig_cli.rig.eyes import Eye
from toporig_cli.rig.lid_follow import lid_follow_targets
from toporig_cli.rig.targets import ExtraPrimitive


@dataclass
class HeadParts:
    """What the rig found on a head and added to it.

    Attributes:
        eyes: ``rig.eyes.Eye`` per eye found (their added parts in ``Eye.extras``).
        eye_ids: welded vertices of every eye.
        oral: the input's own teeth/tongue/bag (``rig.mouth.find_oral_geometry``), or None.
        oral_ids: its welded vertices (eye vertices left out).
        mouth_parts: the inserted inner mouth (``rig.procedural_mouth``), or [].
    """

    eyes: list[Eye]
    eye_ids: np.ndarray
    oral: mo.OralParts | None
    oral_ids: np.ndarray
    mouth_parts: list[ExtraPrimitive]

    @property
    def has_oral(self) -> bool:
        """Whether the input has oral geometry of its own."""
        return self.oral is not None and not self.oral.empty


@dataclass
class JawMotion:
    """The lower jaw's rigid motion per learned control: rotations (C, 3, 3), translations
    (C, 3) (identity for controls that do not move the jaw)."""

    rotations: np.ndarray
    translations: np.ndarray


@dataclass
class Targets:
    """Attributes: deltas (K, V, 3) float32 per name; extras: the added parts with their
    (K, N, 3) deltas; jaw_rotations (K, 3, 3), jaw_translations (K, 3): the jaw motion of
    names with one learned source (identity otherwise)."""

    deltas: np.ndarray
    extras: list[ExtraPrimitive]
    jaw_rotations: np.ndarray
    jaw_translations: np.ndarray


def assemble_targets(names: Sequence[str], sources: Sequence[tuple[str, ...]],
                     learned: np.ndarray, controls: Sequence[str], jaw: JawMotion,
                     recess: dict, parts: HeadParts, mesh: WeldedMesh, lm: LandmarkSet,
                     gaze_skin: dict[str, np.ndarray], gaze_max_deg: dict | None,
                     info: dict) -> Targets:
    """Every name's deltas (see the module docstring).

    ``learned`` (C, V, 3) are the deltas of ``controls``; ``recess`` maps a blink to (eye
    index, (3,) shift) (``rig.blinks.hold_eyes``); ``gaze_skin`` the prior's eyeLook
    skin motion ({} for rigid eyeballs). Sets ``info["gaze"]`` (and ``info["tongueOut"]`` when
    there is no tongue to move)."""
    row = {c: i for i, c in enumerate(controls)}
    eyes, up, forward = parts.eyes, lm.up, lm.forward
    k, v_count = len(names), len(mesh.vertices)
    deltas = np.zeros((k, v_count, 3), np.float32)
    eye_extras = [(e_i, x_i, x) for e_i, e in enumerate(eyes) for x_i, x in enumerate(e.extras)]
    extra_d = [np.zeros((k, len(x.positions), 3)) for _, _, x in eye_extras]
    mouth_d = [np.zeros((k, len(x.positions), 3)) for x in parts.mouth_parts]
    jaw_r = np.tile(np.eye(3), (k, 1, 1))
    jaw_t = np.zeros((k, 3))
    bag_follow = _bag_follow(parts, mesh, lm)
    gaze_cache = {e_i: gz.eye_gaze_targets(e, mesh.vertices, up, forward, gaze_max_deg)
                  for e_i, e in enumerate(eyes)}
    lids = (lid_follow_targets(gaze_skin, eyes, mesh.vertices, up, forward, gaze_max_deg,
                               rigid=np.concatenate([parts.eye_ids, parts.oral_ids]))
            if gaze_skin else {})
    info["gaze"] = "lids follow" if lids else "rigid eyeballs"
    tongue_src = None
    for j, (name, src) in enumerate(zip(names, sources)):
        if not src and name == "tongueOut":
            tongue_src = j
            continue
        for s in src:
            if s in GAZE:
                if s in lids:
                    deltas[j] += lids[s]
                for e_i, e in enumerate(eyes):
                    welded_g, extra_g = gaze_cache[e_i]
                    if s in welded_g:
                        deltas[j, e.vertices] += welded_g[s].astype(np.float32)
                    for n_i, (ee, x_i, x) in enumerate(eye_extras):
                        if ee == e_i and s in extra_g[x_i]:
                            extra_d[n_i][j] += extra_g[x_i][s]
                continue
            deltas[j] += learned[row[s]]
            if s in recess:
                e_i, shift = recess[s]
                deltas[j, eyes[e_i].vertices] += shift.astype(np.float32)
                for n_i, (ee, _, _) in enumerate(eye_extras):
                    if ee == e_i:
                        extra_d[n_i][j] += shift
            if parts.mouth_parts:
                r_, t_ = jaw.rotations[row[s]], jaw.translations[row[s]]
                for m_i, x in enumerate(parts.mouth_parts):
                    rigid = mo.rigid_deltas(x.positions, r_[None], t_[None], x.jaw_weight)[0]
                    if m_i in bag_follow:
                        ids, w = bag_follow[m_i]
                        rigid = (1 - w[:, None]) * rigid + w[:, None] * learned[row[s]][ids]
                    mouth_d[m_i][j] += rigid
        if len(src) == 1 and src[0] in row:
            jaw_r[j], jaw_t[j] = jaw.rotations[row[src[0]]], jaw.translations[row[src[0]]]
    if tongue_src is not None:
        _tongue_out(tongue_src, deltas, mouth_d, parts, mesh, lm, info)
    extras: list[ExtraPrimitive] = []
    for (_, _, x), d in zip(eye_extras, extra_d):
        x.deltas = d.astype(np.float32)
        extras.append(x)
    for x, d in zip(parts.mouth_parts, mouth_d):
        x.deltas = d.astype(np.float32)
        extras.append(x)
    return Targets(deltas, extras, jaw_r, jaw_t)


def _bag_follow(parts: HeadParts, mesh: WeldedMesh, lm: LandmarkSet) -> dict:
    """Inserted mouth bag index -> (skin vertex ids, weights) it follows (``skin_follow``)."""
    skin_ids = np.setdiff1d(np.arange(len(mesh.vertices)),
                            np.concatenate([parts.eye_ids, parts.oral_ids]))
    width = float(np.linalg.norm(lm.points[61] - lm.points[291])) \
        if np.isfinite(lm.points[[61, 291]]).all() else 0.0
    return {m_i: mo.skin_follow(x.positions, mesh.vertices[skin_ids], skin_ids, width)
            for m_i, x in enumerate(parts.mouth_parts)
            if x.role == "mouth_bag" and width > 0 and len(skin_ids)}


def _tongue_out(j: int, deltas: np.ndarray, mouth_d: list[np.ndarray], parts: HeadParts,
                mesh: WeldedMesh, lm: LandmarkSet, info: dict) -> None:
    """Target ``j`` (tongueOut): the inserted tongue, else the input's, moved out of the
    mouth."""
    lip_front = lm.points[0]
    tongue_parts = [i for i, x in enumerate(parts.mouth_parts) if x.role == "tongue"]
    if tongue_parts:
        for i in tongue_parts:
            mouth_d[i][j] = mo.tongue_out_target(parts.mouth_parts[i].positions, lm.up,
                                                 lm.forward, lip_front)
    elif parts.has_oral and len(parts.oral.tongue):
        deltas[j, parts.oral.tongue] = mo.tongue_out_target(
            mesh.vertices[parts.oral.tongue], lm.up, lm.forward, lip_front)
    else:
        info["tongueOut"] = "no tongue: the target is empty"
