"""``toporig animate``: facial performance captures -> glTF morph-weight animations."""

from toporig_cli.animate.anim import write_animation
from toporig_cli.animate.capture import Capture, read_capture

__all__ = ["Capture", "read_capture", "write_animation"]
