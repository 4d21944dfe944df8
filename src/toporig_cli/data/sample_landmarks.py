"""A training sample's landmarks: detected on the sample's own mesh by the inference
detector (``landmarks``), else the ICT template's embedding carried onto it by closest point.
"""

from __future__ import annotations

import logging

import numpy as np

from toporig_cli.data import variants as var
from toporig_cli.data.ict import ICTModel
from toporig_cli.errors import ToporigError
from toporig_cli.landmarks.schema import NUM_LANDMARKS
from toporig_cli.prior.surface import closest_on_surface

log = logging.getLogger(__name__)


def closest_anchor(vertices: np.ndarray, faces: np.ndarray,
                   points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Anchor (L, 3) points (NaN allowed) on a mesh by closest point: face (L,) int64 (-1 for
    NaN), bary (L, 3), the surface points (L, 3)."""
    ok = np.isfinite(points).all(axis=1)
    face = np.full(len(points), -1, np.int64)
    bary = np.zeros((len(points), 3))
    pts = np.full((len(points), 3), np.nan)
    if ok.any():
        f, b, _, _ = closest_on_surface(vertices, faces, points[ok], None, None, k=8)
        face[ok], bary[ok] = f, b
        pts[ok] = np.einsum("lci,lc->li", vertices[faces[f]], b)
    return face, bary, pts


DETECTOR_GATE_MM = 12.0
"""A detection whose median distance to the template-embedding landmarks exceeds this (mm at a
240 mm head height) is rejected in favour of the embedding (typically 1-3 mm)."""


def detect_or_fallback(vertices: np.ndarray, faces: np.ndarray, up: np.ndarray,
                       forward: np.ndarray, fallback_points: np.ndarray | None,
                       use_detector: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """Landmarks of a sample: the inference detector, else ``fallback_points`` (L, 3) in the
    sample's frame anchored by closest point. Returns points, face, bary and the source:
    "detector", "fallback" (detection failed) or "fallback_rejected" (detection disagreed with
    the template embedding by more than ``DETECTOR_GATE_MM``)."""
    source = "fallback"
    if use_detector:
        try:
            from toporig_cli.landmarks import detect_landmarks

            ls = detect_landmarks(vertices, faces, up=up, forward=forward)
            if fallback_points is None:
                return ls.points, ls.face, ls.bary, "detector"
            ok = np.isfinite(ls.points).all(1) & np.isfinite(fallback_points).all(1)
            h = vertices @ up
            mm = 240.0 / max(float(h.max() - h.min()), 1e-12)
            gap = np.linalg.norm(ls.points[ok] - fallback_points[ok], axis=1) * mm
            if ok.sum() >= 100 and float(np.median(gap)) <= DETECTOR_GATE_MM:
                return ls.points, ls.face, ls.bary, "detector"
            log.info("detection rejected (median %.1f mm from the template embedding)",
                     float(np.median(gap)) if ok.any() else float("nan"))
            source = "fallback_rejected"
        except (ToporigError, ImportError) as exc:
            log.info("landmark detection failed (%s); using the template embedding", exc)
    if fallback_points is None:
        nan = np.full((NUM_LANDMARKS, 3), np.nan)
        return nan, np.full(NUM_LANDMARKS, -1), np.zeros((NUM_LANDMARKS, 3)), "none"
    face, bary, pts = closest_anchor(vertices, faces, fallback_points)
    return pts, face, bary, source


def template_embedding(model: ICTModel, use_detector: bool = True) -> dict[str, np.ndarray]:
    """Landmarks detected once on the ICT template (skin + eyes), as ICT triangle ids + bary.

    Returns {"face": (478,) int64 into ``model.triangles`` (-1 missing), "bary": (478, 3)}.
    """
    variant = var.make_variant(model, var.VariantSpec(groups=("skin", "eyeballs", "eye_sockets")))
    v = model.neutral[variant.vertex_ids]
    face = np.full(NUM_LANDMARKS, -1, np.int64)
    bary = np.zeros((NUM_LANDMARKS, 3))
    if use_detector:
        try:
            from toporig_cli.landmarks import detect_landmarks

            ls = detect_landmarks(v, variant.faces, up=np.array([0.0, 1.0, 0.0]),
                                  forward=np.array([0.0, 0.0, 1.0]))
            ok = ls.face >= 0
            face[ok] = variant.face_ids[ls.face[ok]]
            bary[ok] = ls.bary[ok]
        except (ToporigError, ImportError) as exc:
            log.warning("landmarks on the ICT template failed: %s", exc)
    return {"face": face, "bary": bary}


def embedding_points(vertices: np.ndarray, triangles: np.ndarray,
                     emb: dict[str, np.ndarray]) -> np.ndarray:
    """(478, 3) points of a template embedding on ICT-topology vertices (V, 3)."""
    from toporig_cli.landmarks.schema import evaluate_anchors

    return evaluate_anchors(vertices, triangles, emb["face"], emb["bary"])
