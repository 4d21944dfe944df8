"""Blinks that close on any eye: the carried eyeBlink scaled until the lid gap closes as far as
the template's own blink closes it.

The template's blink moves the upper lid by the template's own lid gap. A head whose eyes open
wider (a cartoon's big eyes, a wide-eyed sculpt) keeps a strip of eye showing at full weight.
``close_lids`` measures the upper-to-lower lid gap at three landmark pairs per eye (MediaPipe's
eye-aspect pairs), on the lid vertices nearest each landmark (a lid landmark often lies on the
eyeball, which a blink does not move), before and after the blink, on the head and on the
template, and lengthens that eye's blink until it leaves (median over the pairs) the gap the
template's blink leaves. Where a pair needs more than the median (on the cartoon's right eye the
inner pair needs 2.42 against the median's 1.65, and a 5 mm strip stayed open there), the gain
rises toward that pair's across the eye (``gain_across_eye``). It only ever lengthens a blink
(gain >= 1, at most ``MAX_GAIN``), and only where the eye opens wider than the template's
(``WIDER``), so a head the template fits is untouched.

``toporig rig`` lengthens blinks only on heads whose lids it cannot turn shut instead
(``rig.lid_shut.prior_config``: an eye without its own triangles, inserted into a sculpt):
lengthened, the cartoon's blinks tore and axis-aligned_2037's made a spike
(``benchmarks/results/check_blink_turn``).

Dimension letters: K controls, V head vertices, L = 478 landmarks.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

LID_PAIRS: tuple[tuple[str, tuple[int, int], tuple[tuple[int, int], ...]], ...] = (
    ("eyeBlink_R", (3, 4), ((159, 145), (158, 153), (160, 144))),
    ("eyeBlink_L", (5, 6), ((386, 374), (385, 380), (387, 373))),
)
"""Per blink: the (upper, lower) lid labels of ``prior.seams.seam_labels`` with
``MEDIAPIPE_SEAMS`` (eye_a is the subject's right eye) and (upper, lower) lid-margin landmark
pairs of that eye."""
MAX_GAIN = 2.5
"""The most a blink is lengthened."""
WIDER = 1.3
"""An eye's lid gap must exceed the template's by this factor (median over its pairs) for its
blink to be lengthened. On heads whose eyes open about as the template's (the built data's ICT
identities, big-eye warps included) the carried blink already matches the targets, and
lengthening it measured worse (every eye: test MAE/Q95 0.085/0.674 -> 0.086/0.682 mm; pairs
over 1.2x: val blink MAE 0.161 -> 0.168 mm)."""


def lid_gaps(vertices: np.ndarray, labels: np.ndarray, landmarks: np.ndarray, delta: np.ndarray,
             sides: tuple[int, int], pairs: tuple[tuple[int, int], ...]
             ) -> tuple[np.ndarray, np.ndarray]:
    """Vertical (Y) upper-minus-lower lid gaps (P,) at neutral and with ``delta`` (V, 3)
    applied, between the vertices labelled ``sides`` (``labels`` (V,)) nearest each pair's
    ``landmarks`` (L, 3); NaN where a landmark or a lid is missing."""
    g0 = np.full(len(pairs), np.nan)
    g1 = np.full(len(pairs), np.nan)
    ids = [np.flatnonzero(labels == side) for side in sides]
    if not all(len(i) for i in ids):
        return g0, g1
    near = []
    for side_ids, col in zip(ids, np.array(pairs).T):
        pts = landmarks[col]
        ok = np.isfinite(pts).all(1)
        got = np.full(len(col), -1)
        if ok.any():
            got[ok] = side_ids[cKDTree(vertices[side_ids]).query(pts[ok])[1]]
        near.append(got)
    up, lo = near
    ok = (up >= 0) & (lo >= 0)
    moved = vertices[:, 1] + delta[:, 1]
    g0[ok] = vertices[up[ok], 1] - vertices[lo[ok], 1]
    g1[ok] = moved[up[ok]] - moved[lo[ok]]
    return g0, g1


def pair_gains(head_gaps: tuple[np.ndarray, np.ndarray],
               template_gaps: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """(P,) per landmark pair, the factor that makes the head's blink leave the gap the
    template's blink leaves (both in the template's frame; measured between the lid vertices
    beside the seam, so even a closed blink leaves one), clipped to [1, ``MAX_GAIN``]; NaN
    where it cannot be measured."""
    g0, g1 = head_gaps
    _, t1 = template_gaps
    travel = g0 - g1
    ok = np.isfinite(g0) & np.isfinite(travel) & np.isfinite(t1) & (travel > 0)
    gain = np.full(len(g0), np.nan)
    gain[ok] = np.clip((g0[ok] - t1[ok]) / travel[ok], 1.0, MAX_GAIN)
    return gain


def opens_wider(head_gaps: tuple[np.ndarray, np.ndarray],
                template_gaps: tuple[np.ndarray, np.ndarray]) -> bool:
    """Whether the head's eye opens more than ``WIDER`` times the template's (median over the
    pairs of the neutral gaps' ratio)."""
    g0, t0 = head_gaps[0], template_gaps[0]
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(t0 > 0, g0 / t0, np.nan)
    return bool(np.isfinite(ratio).any() and np.nanmedian(ratio) > WIDER)


def close_lids(deltas: np.ndarray, controls: tuple[str, ...], head: tuple, template: tuple
               ) -> tuple[np.ndarray, dict[str, float]]:
    """``deltas`` (K, V, 3) with each blink in ``controls`` lengthened by the median of its
    ``pair_gains``, more across the eye where a pair needs more (``gain_across_eye``). The pairs'
    own gains, interpolated without the median's floor, measured worse: the middle pair's gain
    leaves the template's gap there, and the lid no longer met at its middle.

    ``head`` and ``template`` are (vertices (., 3), seam labels (.,), landmarks (L, 3)), both
    in the template's frame (Y up); the template's also carries its (53, N, 3) ICT-order deltas
    as a fourth item. Returns the deltas and the gain applied per blink."""
    from toporig_cli.controls import ICT_NAMES

    out, gains = deltas, {}
    t_vertices, t_labels, t_landmarks, t_deltas = template
    for name, sides, pairs in LID_PAIRS:
        if name not in controls:
            continue
        k = controls.index(name)
        gaps = lid_gaps(*head, deltas[k], sides, pairs)
        t_gaps = lid_gaps(t_vertices, t_labels, t_landmarks, t_deltas[ICT_NAMES.index(name)],
                          sides, pairs)
        per_pair = pair_gains(gaps, t_gaps)
        gain = 1.0
        if opens_wider(gaps, t_gaps) and np.isfinite(per_pair).any():
            gain = float(np.nanmedian(per_pair))
        gains[name] = gain
        if gain > 1.0:
            if out is deltas:
                out = deltas.copy()
            out[k] *= gain_across_eye(head[0][:, 0], head[2], pairs, per_pair, gain)[:, None]
    return out, gains


def gain_across_eye(x: np.ndarray, landmarks: np.ndarray, pairs: tuple[tuple[int, int], ...],
                    per_pair: np.ndarray, gain: float) -> np.ndarray:
    """(V,) the factor of each vertex of x-coordinate ``x`` (V,): the ``per_pair`` gains (P,) of
    the landmark ``pairs`` interpolated across the eye (linearly in x between the pairs'
    midpoints in ``landmarks`` (L, 3), flat beyond the outermost), but never under ``gain``, the
    median, which closes the middle of the lid."""
    mid = np.array([0.5 * (landmarks[a, 0] + landmarks[b, 0]) for a, b in pairs])
    ok = np.isfinite(mid) & np.isfinite(per_pair)
    order = np.argsort(mid[ok])
    return np.maximum(gain, np.interp(x, mid[ok][order], per_pair[ok][order]))
