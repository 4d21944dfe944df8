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
5. ``append_eyelashes``: ICT's eyelash cards, reshaped alike and decimated, appended after
   every other vertex. A head's own lashes (separate cards, or cards welded to the lid
   margin) then take lash motion, which swings their tips further than the lid margin moves.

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
from toporig_cli.prior.template import GROUPS, LASHES, Template

DEFAULT_VERTICES = 30_000
"""Remeshed vertex budget: about ICT's own density around the lids and lips with the adaptive
remesh (the template ships as float16 deltas, ~10 MB)."""


LASH_VERTICES = 1000
"""Decimation budget of the eyelash cards (ICT's have 1,368 vertices)."""


def identity_coefficients(ict: ICTModel, coeff_scale: float = 0.3, seed: int = 0) -> np.ndarray:
    """(M,) the template identity's PCA coefficients (normal, x ``coeff_scale``)."""
    rng = np.random.default_rng(seed)
    return rng.normal(0.0, 1.0, len(ict.identity_modes)) * coeff_scale


def build_template(ict: ICTModel, vertices: int = DEFAULT_VERTICES, coeff_scale: float = 0.3,
                   seed: int = 0, mouth_open: float = 0.5) -> Template:
    """The bundled template (see the module docstring). Deterministic for a seed."""
    from toporig_cli.landmarks import detect_landmarks

    base = Template.from_ict(ict, ict_landmark_anchors(ict))
    coeffs = identity_coefficients(ict, coeff_scale, seed)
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
    head = Template(vertices=nv, faces=nf, deltas=deltas, group=group, anchors=anchors,
                    name=f"toporig template (ICT FaceKit identity seed {seed}, "
                         f"{len(nv)} vertices)", identity=identity)
    return append_eyelashes(head, ict, coeffs)


def append_eyelashes(template: Template, ict: ICTModel, coeffs: np.ndarray,
                     vertices: int = LASH_VERTICES) -> Template:
    """``template`` with ICT's eyelash cards appended as group ``LASHES``: reshaped by the
    identity ``coeffs`` (M,), decimated so every new vertex has a known ICT lash point, and the
    53 expressions and identity modes carried there exactly. Appended after the other vertices,
    so the anchors and a correction fitted before keep their indices."""
    ids = np.flatnonzero(ict.part_mask("eyelashes"))
    tris = np.asarray(ict.triangles, np.int64)
    local = np.full(len(ict.neutral), -1, np.int64)
    local[ids] = np.arange(len(ids))
    lash_f = local[tris[(local[tris] >= 0).all(1)]]
    modes = np.asarray(ict.identity_modes, np.float64)[:, ids]
    lash_v = np.asarray(ict.neutral, np.float64)[ids] + np.tensordot(coeffs, modes, axes=1)
    nv, nf, face, bary = provenance_remesh(lash_v, lash_f, np.zeros(len(ids), np.int64),
                                           np.zeros_like(lash_v), RemeshSpec("decimate", vertices))
    deltas = barycentric_truth(np.asarray(ict.expressions, np.float32)[:, ids], lash_f, face,
                               bary).astype(np.float32)
    identity = barycentric_truth(modes.astype(np.float32), lash_f, face, bary).astype(np.float32)
    n = len(template.vertices)
    carried = None if template.identity is None else np.concatenate([template.identity, identity],
                                                                     axis=1)
    return Template(vertices=np.r_[template.vertices, nv], faces=np.r_[template.faces, nf + n],
                    deltas=np.concatenate([template.deltas, deltas], axis=1),
                    group=np.r_[template.group, np.full(len(nv), LASHES, np.int64)],
                    anchors=template.anchors, name=f"{template.name}, {len(nv)} lash vertices",
                    identity=carried)
