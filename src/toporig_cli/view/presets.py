"""Viewer presets: expressions and visemes as ARKit blendshape mixes, mapped to ICT controls.

The mixes are hand-set, in the spirit of the ARKit-to-viseme tables of lip-sync tools (no
single standard exists); ``browInnerUp`` and ``cheekPuff`` drive both ICT halves.
"""

from __future__ import annotations

from toporig_cli.animate.capture import ict_sources

PRESETS: dict[str, dict[str, float]] = {
    "Smile + blink": {"mouthSmileLeft": 0.8, "mouthSmileRight": 0.8, "cheekSquintLeft": 0.4,
                      "cheekSquintRight": 0.4, "eyeBlinkLeft": 1.0, "eyeBlinkRight": 1.0},
    "Surprise": {"browInnerUp": 0.9, "browOuterUpLeft": 0.8, "browOuterUpRight": 0.8,
                 "eyeWideLeft": 0.7, "eyeWideRight": 0.7, "jawOpen": 0.45},
    "Disgust": {"noseSneerLeft": 0.8, "noseSneerRight": 0.8, "mouthUpperUpLeft": 0.6,
                "mouthUpperUpRight": 0.6, "browDownLeft": 0.5, "browDownRight": 0.5,
                "cheekSquintLeft": 0.3, "cheekSquintRight": 0.3, "mouthFrownLeft": 0.3,
                "mouthFrownRight": 0.3},
    "Viseme AA (father)": {"jawOpen": 0.6, "mouthLowerDownLeft": 0.3,
                           "mouthLowerDownRight": 0.3},
    "Viseme EE (see)": {"jawOpen": 0.15, "mouthStretchLeft": 0.5, "mouthStretchRight": 0.5,
                        "mouthSmileLeft": 0.3, "mouthSmileRight": 0.3},
    "Viseme OO (you)": {"jawOpen": 0.15, "mouthPucker": 0.8, "mouthFunnel": 0.5},
    "Viseme CH (chin)": {"jawOpen": 0.2, "mouthFunnel": 0.6, "mouthShrugUpper": 0.3},
    "Viseme FV (five)": {"mouthRollLower": 0.6, "mouthUpperUpLeft": 0.3,
                         "mouthUpperUpRight": 0.3},
    "Viseme MBP (mom)": {"mouthPressLeft": 0.6, "mouthPressRight": 0.6, "mouthClose": 0.3,
                         "mouthRollLower": 0.2, "mouthRollUpper": 0.2},
}


def preset_weights(name: str) -> dict[str, float]:
    """ICT control -> weight of one preset (KeyError for an unknown preset)."""
    out: dict[str, float] = {}
    for arkit, w in PRESETS[name].items():
        for ict in ict_sources(arkit) or ():
            out[ict] = w
    return out
