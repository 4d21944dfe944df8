"""Prototype: the template's MediaPipe anchors read off the template as the prior fits it onto
a head (align, TPS warp, ``prior.register``), as landmarks. What ships is ``prior.refine``
(one round, lip and eye contours kept)."""
import numpy as np

from toporig_cli.prior.expressions import PriorConfig, fit_to_head
from toporig_cli.prior.template import bundled_template


def registered_landmarks(verts: np.ndarray, faces: np.ndarray, pts: np.ndarray,
                         cfg: PriorConfig = PriorConfig()) -> tuple[np.ndarray, np.ndarray]:
    """(478, 3) anchors on the registered template, and on the only warped one, in the head's
    frame."""
    tmpl = bundled_template()
    fit = fit_to_head(verts, faces, pts, tmpl, cfg)
    unregistered = fit_to_head(verts, faces, pts, tmpl, PriorConfig(register=None))
    inverse = fit.to_template.inverse()
    return (inverse.apply(tmpl.anchors.evaluate(fit.template)),
            inverse.apply(tmpl.anchors.evaluate(unregistered.template)))
