"""Build the prior's bundled template from ICT FaceKit: a head our pipeline generates, not an
ICT file.

Stages of ``build_template``:

1. ``region``: ICT's face/head region with its mouth and eye sockets, eyeballs, teeth, gums and
   tongue (``Template.from_ict``).
2. ``reshape``: a mild PCA identity (ICT's expressions are identity-independent deltas).
3. ``remesh``: curvature-adaptive isotropic remeshing in a mouth-open pose, so lips keep their
   own vertices; every new vertex has a known ICT surface point (``provenance_remesh``), so
   its 53 expressions are carried exactly (barycentric).
4. ``landmarks``: MediaPipe's 478 landmarks detected on the new neutral, the way a user's
   head gets them.

ICT's 100 identity modes are carried through the remesh like the expressions, so the prior can
fit the template's identity to a head (``prior.identity``).
"""

from __future__ import annotations

import numpy as np

from toporig_cli.controls import ICT_NAMES
from toporig_cli.data.anchors import IRIS, ict_landmark_anchors
from toporig_cli.data.ict import ICTModel
from toporig_cli.data.remesh import RemeshSpec
from toporig_cli.data.transfer import barycentric_truth, provenance_remesh
from toporig_cli.data.variants import GROUP_ID
from toporig_cli.prior.fit import TemplateAnchors
from toporig_cli.prior.template import GROUPS, Template

DEFAULT_VERTICES = 30_000
"""Remeshed vertex budget: about ICT's own density around the lids and lips with the adaptive
remesh (the template ships as float16 deltas, ~10 MB)."""


def build_template(ict: ICTModel, vertices: int = DEFAULT_VERTICES, coeff_scale: float = 0.3,
                   seed: int = 0, mouth_open: float = 0.5) -> Template:
    """The bundled template (see the module docstring). Deterministic for a seed."""
    from toporig_cli.landmarks import detect_landmarks

    base = Template.from_ict(ict, ict_landmark_anchors(ict))
    rng = np.random.default_rng(seed)
    coeffs = rng.normal(0.0, 1.0, len(ict.identity_modes)) * coeff_scale
    neutral = base.vertices + np.tensordot(coeffs, base.identity, axes=1)
    jaw = mouth_open * base.deltas[ICT_NAMES.index("jawOpen")].astype(np.float64)
    groups = np.array([GROUP_ID[g] for g in GROUPS])[base.group]
    nv, nf, face, bary = provenance_remesh(neutral, base.faces, groups, jaw,
                                           RemeshSpec("adaptive", vertices))
    deltas = barycentric_truth(base.deltas, base.faces, face, bary).astype(np.float32)
    identity = barycentric_truth(base.identity, base.faces, face, bary).astype(np.float32)
    group = base.group[base.faces[face, 0]]
    keep = np.flatnonzero((group[nf] <= GROUPS.index("eyeballs")).all(1))  # skin + eyes
    ls = detect_landmarks(nv, nf[keep], up=np.array([0.0, 1.0, 0.0]),
                          forward=np.array([0.0, 0.0, 1.0]))
    lm_face = np.where(ls.face >= 0, keep[np.maximum(ls.face, 0)], -1)
    lm_face[IRIS] = -1
    anchors = TemplateAnchors.from_faces(nf, lm_face, np.where(lm_face[:, None] >= 0, ls.bary,
                                                               0.0))
    return Template(vertices=nv, faces=nf, deltas=deltas, group=group, anchors=anchors,
                    name=f"toporig template (ICT FaceKit identity seed {seed}, "
                         f"{len(nv)} vertices)", identity=identity)
