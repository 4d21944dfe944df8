"""The control vocabulary: the 53 ICT FaceKit expression controls, in ICT order, used everywhere.

The paper numbers controls by their index in ICT's ``vertex_indices.json["expressions"]``:
AU12-AU19 are the eight ``eyeLook*`` gaze controls and AU26 is ``jawOpen``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

ICT_NAMES: tuple[str, ...] = (
    "browDown_L", "browDown_R", "browInnerUp_L", "browInnerUp_R", "browOuterUp_L",
    "browOuterUp_R", "cheekPuff_L", "cheekPuff_R", "cheekSquint_L", "cheekSquint_R",
    "eyeBlink_L", "eyeBlink_R", "eyeLookDown_L", "eyeLookDown_R", "eyeLookIn_L",
    "eyeLookIn_R", "eyeLookOut_L", "eyeLookOut_R", "eyeLookUp_L", "eyeLookUp_R",
    "eyeSquint_L", "eyeSquint_R", "eyeWide_L", "eyeWide_R", "jawForward", "jawLeft",
    "jawOpen", "jawRight", "mouthClose", "mouthDimple_L", "mouthDimple_R", "mouthFrown_L",
    "mouthFrown_R", "mouthFunnel", "mouthLeft", "mouthLowerDown_L", "mouthLowerDown_R",
    "mouthPress_L", "mouthPress_R", "mouthPucker", "mouthRight", "mouthRollLower",
    "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper", "mouthSmile_L", "mouthSmile_R",
    "mouthStretch_L", "mouthStretch_R", "mouthUpperUp_L", "mouthUpperUp_R", "noseSneer_L",
    "noseSneer_R",
)

NUM_CONTROLS = len(ICT_NAMES)

POSED_OVER: dict[str, str] = {"mouthClose": "jawOpen"}
"""Controls defined on top of another, in ICT as in ARKit: mouthClose closes the lips over an
open jaw. ICT's lifts the lower lip by the 3.8 cm jawOpen drops it, so on the neutral alone it
drives the lower lip up into the upper one. Contact sheets show it, and ``toporig check`` judges
it, posed over its base."""


def rest_pose(name: str, names: Sequence[str], deltas: np.ndarray) -> np.ndarray | None:
    """(V, 3) deltas of the control ``name`` is posed over (``POSED_OVER``), read from the
    targets ``names`` (K,) / ``deltas`` (K, V, 3); None when it has no base or the base is not
    among them."""
    base = POSED_OVER.get(name)
    names = list(names)
    return np.asarray(deltas[names.index(base)]) if base in names else None

_REGION_BY_PREFIX = (
    ("brow", "brow"), ("eye", "eye"), ("cheek", "cheek"), ("jaw", "jaw"),
    ("mouth", "mouth"), ("nose", "nose"),
)

_SIDE_SWAP = {"left": "right", "right": "left"}


@dataclass(frozen=True)
class Control:
    """One expression control: its paper AU index, names, region and mirror."""

    au: int
    name: str
    arkit: str
    region: str
    side: str  # "left", "right" or "center" (jawLeft/mouthRight are centre controls that mirror)
    mirror: str  # ICT name of the left/right counterpart (itself for symmetric controls)


def _arkit_name(name: str) -> str:
    if name.endswith("_L"):
        return name[:-2] + "Left"
    if name.endswith("_R"):
        return name[:-2] + "Right"
    return name


def _mirror_name(name: str) -> str:
    if name.endswith("_L"):
        return name[:-2] + "_R"
    if name.endswith("_R"):
        return name[:-2] + "_L"
    if name.endswith("Left"):
        return name[:-4] + "Right"
    if name.endswith("Right"):
        return name[:-5] + "Left"
    return name


def _make(au: int, name: str) -> Control:
    region = next(r for prefix, r in _REGION_BY_PREFIX if name.startswith(prefix))
    side = {"_L": "left", "_R": "right"}.get(name[-2:], "center")
    return Control(au=au, name=name, arkit=_arkit_name(name), region=region, side=side,
                   mirror=_mirror_name(name))


CONTROLS: tuple[Control, ...] = tuple(_make(i, n) for i, n in enumerate(ICT_NAMES))
BY_NAME: dict[str, Control] = {c.name: c for c in CONTROLS}

GAZE: tuple[str, ...] = tuple(n for n in ICT_NAMES if n.startswith("eyeLook"))
"""AU12-AU19: rigid eyeball rotation, not learned."""

LEARNED: tuple[str, ...] = tuple(n for n in ICT_NAMES if n not in GAZE)
"""The 45 non-gaze controls the network predicts."""

EYE_IMAGE_SUPERVISED: tuple[str, ...] = (
    "eyeBlink_L", "eyeBlink_R", "eyeSquint_L", "eyeSquint_R",
    "eyeWide_L", "eyeWide_R", "cheekSquint_L", "cheekSquint_R",
)
"""The 8 eye-region controls that get image supervision in stage 2."""

BLINKS: tuple[str, ...] = ("eyeBlink_L", "eyeBlink_R")

REFINEMENT: tuple[str, ...] = tuple(ICT_NAMES[au] for au in (24, 25, 26, 27, 28, 33, 34, 40))
"""Mesh-only refinement streams of stage 2: AU24, 25, 26, 27, 28, 33, 34, 40."""

STREAM2_DROPPED: tuple[str, ...] = ("eyeBlink_L", "eyeBlink_R", "eyeWide_L", "eyeWide_R")
"""Controls left out of the transferred (remeshed) stream: their transferred targets are
unreliable (measured by ``data.transfer_error.measure_transfer_error``: 28-48% relative error
against the known answer, against under 10% for most controls; the thin lids mix across the eye
opening)."""

ARKIT_NAMES: tuple[str, ...] = (
    "browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight",
    "cheekPuff", "cheekSquintLeft", "cheekSquintRight", "eyeBlinkLeft", "eyeBlinkRight",
    "eyeLookDownLeft", "eyeLookDownRight", "eyeLookInLeft", "eyeLookInRight",
    "eyeLookOutLeft", "eyeLookOutRight", "eyeLookUpLeft", "eyeLookUpRight", "eyeSquintLeft",
    "eyeSquintRight", "eyeWideLeft", "eyeWideRight", "jawForward", "jawLeft", "jawOpen",
    "jawRight", "mouthClose", "mouthDimpleLeft", "mouthDimpleRight", "mouthFrownLeft",
    "mouthFrownRight", "mouthFunnel", "mouthLeft", "mouthLowerDownLeft", "mouthLowerDownRight",
    "mouthPressLeft", "mouthPressRight", "mouthPucker", "mouthRight", "mouthRollLower",
    "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper", "mouthSmileLeft", "mouthSmileRight",
    "mouthStretchLeft", "mouthStretchRight", "mouthUpperUpLeft", "mouthUpperUpRight",
    "noseSneerLeft", "noseSneerRight", "tongueOut",
)
"""Apple's 52 ARKit blendshape names, in Apple's documented order."""


def arkit_sources(arkit: str) -> tuple[str, ...]:
    """The ICT controls whose sum makes one ARKit shape (``tongueOut`` has none: it is built
    from the inserted tongue)."""
    if arkit in ("browInnerUp", "cheekPuff"):
        return (arkit + "_L", arkit + "_R")
    if arkit == "tongueOut":
        return ()
    matches = tuple(c.name for c in CONTROLS if c.arkit == arkit)
    if not matches:
        raise KeyError(f"unknown ARKit name {arkit!r}")
    return matches


def to_ict_name(name: str) -> str | None:
    """Map an ICT, ARKit (any case) or ``_L/_R``/``Left/Right`` spelling to the ICT name."""
    if name in BY_NAME:
        return name
    lowered = {c.name.lower(): c.name for c in CONTROLS}
    lowered.update({c.arkit.lower(): c.name for c in CONTROLS})
    key = name.strip().replace(" ", "").lower()
    for prefix in ("blendshape.", "blendshapes.", "arkit_", "arkit."):
        key = key.removeprefix(prefix)
    return lowered.get(key)


def parse_controls(spec: str | None, default: tuple[str, ...] = ICT_NAMES) -> tuple[str, ...]:
    """Parse a comma-separated ``--controls`` list into ICT names, in ICT order."""
    if not spec:
        return default
    wanted = set()
    for token in spec.split(","):
        if not token.strip():
            continue
        ict = to_ict_name(token)
        if ict is None:
            raise ValueError(f"unknown control {token.strip()!r}")
        wanted.add(ict)
    return tuple(n for n in ICT_NAMES if n in wanted)
