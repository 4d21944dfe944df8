"""Inner mouth (App. C): detect existing oral geometry and couple teeth rigidly to the jaw.

The upper teeth stay fixed to the upper face; the lower teeth and tongue follow the lower jaw.
Per control, the rigid (R, t) that best maps the neutral lower-jaw landmarks to their predicted
positions (Kabsch) is applied to every lower-tooth vertex, so the teeth never deform.

Dimension letters: V welded vertices, K controls, N jaw landmarks, n vertices of one part.

Which landmarks: ``LOWER_JAW_LANDMARKS`` are the chin and the lower lip, the skin that rides on
the mandible's front. The lateral jaw contour (132, 58, 172, 136, 150 ...) is left out: on ICT's
jawOpen its skin lags the bone (the chin skin moves 4.05 cm where a rigid jaw would move it
4.9 cm) and a Kabsch fit over the contour gives a 28-34 deg jaw rotation against ICT's 25.3 deg,
a 14-16 mm mean lower-teeth error; the chin-and-lower-lip set gives ~2.6 mm. All skin-based
fits under-rotate (~16 deg): the teeth match at the incisors, the error is largest at the
molars (see tests/test_mouth.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from toporig_cli.core.weld import WeldedMesh
from toporig_cli.errors import LandmarkError
from toporig_cli.landmarks.schema import LandmarkSet
from toporig_cli.rig.procedural_mouth import MouthFrame, mouth_frame

LOWER_JAW_LANDMARKS: tuple[int, ...] = (152, 148, 377, 175, 199, 200, 201, 421, 18, 83, 313,
                                         17, 84, 314, 14, 87, 317)
"""MediaPipe points on the mandible's front: chin (152, 148, 377, 175, 199, 200, 201, 421),
below the lip (18, 83, 313), outer lower lip (17, 84, 314), inner lower lip (14, 87, 317).
On ICT's jawOpen with detected landmarks this set gives a 2.6 mm mean lower-teeth error; the
chin alone 18 mm, the outer lip alone 17 mm, chin + lips without 18/83/313/175-201 3.4 mm."""

JAW_CONTROLS: tuple[str, ...] = ("jawForward", "jawLeft", "jawOpen", "jawRight")
"""The controls whose teeth motion is the jaw's (``teeth_targets(controls=...)``). In ICT these
are the only 4 of the 53 shapes that move the lower teeth. The lip controls move the lower lip
and chin skin with the jaw still: a Kabsch fit on them moves the teeth by up to 23 mm mean
(mouthClose; mouthShrugLower 10 mm, mouthRight 9 mm, mouthPucker 8 mm, cheekPuff 6 mm)."""

UPPER_FACE_LANDMARKS: tuple[int, ...] = (1, 4, 6, 168, 197, 195, 33, 133, 362, 263)
"""Rigid upper-face points (nose bridge and eye corners) for following a moving head."""


@dataclass
class OralParts:
    """Oral geometry found in a mesh (welded vertex ids, each (n,) int64).

    Attributes:
        upper_teeth, lower_teeth: teeth (or whole dental-arch meshes) of each jaw.
        tongue: a separate tongue component (empty when there is none or it is merged).
        bag: a separate mouth-interior component (empty when it is part of the face surface;
            ICT's gums+tongue+palate piece lands here), jaw weight blended by height.
        mixed: vertices of other components that span both jaws (e.g. both arches in one
            mesh); they move by ``jaw_weight`` (0 or 1 by height).
        vertices: (M,) all of the above.
        jaw_weight: (M,) float64 per ``vertices``: 0 upper face, 1 lower jaw, blended in between.
        components: {role: component ids}.
        occlusal_height: the up-coordinate of the plane between the jaws.
    """

    upper_teeth: np.ndarray
    lower_teeth: np.ndarray
    tongue: np.ndarray
    bag: np.ndarray
    mixed: np.ndarray
    vertices: np.ndarray
    jaw_weight: np.ndarray
    components: dict[str, list[int]] = field(default_factory=dict)
    occlusal_height: float = 0.0

    @property
    def empty(self) -> bool:
        return len(self.vertices) == 0


def _empty() -> np.ndarray:
    return np.zeros(0, np.int64)


def find_oral_geometry(mesh: WeldedMesh, landmarks: LandmarkSet,
                       exclude_components: tuple[int, ...] = ()) -> OralParts:
    """Detect teeth, tongue, mouth bag components behind the lips (geometry only).

    A component is oral when it has at least 4 faces, is not the face surface (its bbox
    diagonal is under 3 W, W the mouth width, and it does not hold a lip landmark's face), and its centroid lies behind the
    lips (0.3 W in front of the inner-lip midpoint to 2.2 W behind it), within 1.0 W of the
    midline and 1.0 W below / 0.8 W above the lips. Eyes (``exclude_components``) are skipped.

    Roles, in the mouth frame (``procedural_mouth.MouthFrame``):
        - tooth-sized (largest extent under 0.6 W, roots included; second under 0.3 W): a
          tooth, upper or lower by its centroid against the split height (the widest gap between tooth heights, else the lip line);
        - arch-shaped (no vertex within 0.12 W of its centroid in the left/forward plane) and on
          one side of that height: a dental-arch mesh (teeth with or without gums) of that jaw;
        - on one side and not arch-shaped: below, a tongue; above, upper teeth/palate;
        - spanning both jaws: the bag when it is wider than 1.2 W and encloses the others'
          centroids (its jaw weight blends by height, ``height_jaw_weight``), else mixed (its
          vertices below the split height follow the jaw, the rest stay).
    """
    fr = mouth_frame(landmarks)
    W = fr.width
    labels = mesh.components
    n_comp = mesh.num_components
    if n_comp == 0:
        return _parts(fr, [], [], [], [], [], labels, mesh.vertices, 0.0)
    lip_ids = [61, 291, 0, 17, 13, 14, 78, 308]
    counts = np.bincount(labels, minlength=n_comp).astype(float)
    local = fr.to_local(mesh.vertices)
    centroid = np.zeros((n_comp, 3))
    np.add.at(centroid, labels, local)
    centroid /= np.maximum(counts, 1)[:, None]
    lo = np.full((n_comp, 3), np.inf)
    hi = np.full((n_comp, 3), -np.inf)
    np.minimum.at(lo, labels, local)
    np.maximum.at(hi, labels, local)
    extent = hi - lo
    # components holding lip landmarks are the face surface, unless tooth-sized (a parted-lip
    # ray can land on a tooth: on ICT, lm14 and lm87 hit the upper incisors)
    face_comps = {int(labels[mesh.faces[f, 0]]) for f in landmarks.face[lip_ids]
                  if 0 <= f < len(mesh.faces)}
    face_comps = {c for c in face_comps if np.linalg.norm(extent[c]) >= 1.5 * W}
    x, y, z = centroid.T
    n_faces = np.bincount(labels[mesh.faces[:, 0]], minlength=n_comp) if len(mesh.faces) \
        else np.zeros(n_comp, np.int64)
    oral = ((n_faces >= 4) & (np.linalg.norm(extent, axis=1) < 3 * W)
            & (z <= 0.3 * W) & (z >= -2.2 * W)
            & (np.abs(x) <= 1.0 * W) & (y >= -1.0 * W) & (y <= 0.8 * W))
    for c in set(face_comps) | set(exclude_components):
        if 0 <= c < n_comp:
            oral[c] = False
    comps = np.flatnonzero(oral)
    ext_sorted = np.sort(extent, axis=1)
    small = [int(c) for c in comps if ext_sorted[c, 2] < 0.6 * W and ext_sorted[c, 1] < 0.3 * W]
    split = _split_height(centroid[small, 1]) if len(small) >= 2 else 0.0
    upper, lower, tongue, bag, mixed = [], [], [], [], []
    band = 0.1 * W
    for c in comps:
        c = int(c)
        if c in small:
            (upper if centroid[c, 1] > split else lower).append(c)
            continue
        spans = lo[c, 1] < split - band and hi[c, 1] > split + band
        if not spans:
            ids = labels == c
            xz = local[ids][:, [0, 2]]
            gap = np.linalg.norm(xz - centroid[c, [0, 2]], axis=1).min()
            if gap > 0.12 * W:
                (upper if centroid[c, 1] > split else lower).append(c)
            elif centroid[c, 1] < split:
                tongue.append(c)
            else:
                upper.append(c)
            continue
        others = [o for o in comps if o != c]
        inside = np.all((centroid[others] >= lo[c]) & (centroid[others] <= hi[c]), axis=1)
        if extent[c, 0] > 1.2 * W and (len(others) == 0 or inside.mean() >= 0.5):
            bag.append(c)
        else:
            mixed.append(c)
    return _parts(fr, upper, lower, tongue, bag, mixed, labels, local, split)


def _split_height(heights: np.ndarray) -> float:
    """Height between the upper and lower teeth: the middle of the widest gap in sorted
    heights if that gap is the clear break (> 2x the next), else 0 (the lip line)."""
    h = np.sort(heights)
    gaps = np.diff(h)
    k = int(np.argmax(gaps))
    second = np.sort(gaps)[-2] if len(gaps) > 1 else 0.0
    if gaps[k] > 2 * second or len(gaps) == 1:
        return float((h[k] + h[k + 1]) / 2)
    return 0.0


def _parts(fr: MouthFrame, upper, lower, tongue, bag, mixed, labels: np.ndarray,
           local: np.ndarray, split: float) -> OralParts:
    def ids(comps: list[int]) -> np.ndarray:
        return np.flatnonzero(np.isin(labels, comps)) if comps else _empty()

    roles = {"upper_teeth": ids(upper), "lower_teeth": ids(lower), "tongue": ids(tongue),
             "bag": ids(bag), "mixed": ids(mixed)}
    allv = np.concatenate(list(roles.values()))
    weight = np.concatenate([np.zeros(len(roles["upper_teeth"])),
                             np.ones(len(roles["lower_teeth"])),
                             np.ones(len(roles["tongue"]))])
    # the bag's walls blend smoothly; a mixed piece (e.g. both arches in one mesh) splits hard
    # at the split height, so each jaw's part stays rigid
    weight = np.concatenate([weight, height_jaw_weight(local[roles["bag"], 1], split, fr.width),
                             (local[roles["mixed"], 1] < split).astype(float)])
    height = float(fr.origin @ fr.up + split)
    return OralParts(**roles, vertices=allv.astype(np.int64), jaw_weight=weight,
                     components={"upper_teeth": list(upper), "lower_teeth": list(lower),
                                 "tongue": list(tongue), "bag": list(bag), "mixed": list(mixed)},
                     occlusal_height=height)


def height_jaw_weight(height: np.ndarray, split: float, width: float) -> np.ndarray:
    """(n,) jaw weight from height above the mouth frame's origin: 0 above split + 0.1 W, 1
    below split - 0.1 W, smoothstep in between."""
    x = np.clip((split + 0.1 * width - np.asarray(height, float)) / (0.2 * width), 0.0, 1.0)
    return x * x * (3 - 2 * x)


# ---------------------------------------------------------------------------------------------
# Rigid jaw coupling.


def lower_jaw_rigid_motion(neutral_points: np.ndarray, moved_points: np.ndarray,
                           weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Kabsch: the proper rotation R (3, 3) and t (3,) minimising sum w |R x + t - y|^2 over
    (N, 3) neutral x and moved y (NaN rows are ignored). Needs 3 non-collinear points."""
    r, t = jaw_transforms(neutral_points, np.asarray(moved_points, float)[None], weights)
    return r[0], t[0]


def jaw_transforms(neutral_points: np.ndarray, moved_points: np.ndarray,
                   weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Batched Kabsch: (N, 3) neutral, (K, N, 3) moved -> R (K, 3, 3), t (K, 3)."""
    x = np.asarray(neutral_points, float)
    y = np.asarray(moved_points, float)
    if x.ndim != 2 or x.shape[1] != 3 or y.shape[-2:] != x.shape:
        raise ValueError(f"expected neutral (N, 3) and moved (K, N, 3), got {x.shape}, {y.shape}")
    ok = np.isfinite(x).all(1) & np.isfinite(y).all(axis=(0, 2))
    if ok.sum() < 3:
        raise LandmarkError(f"jaw coupling needs at least 3 jaw landmarks, found {int(ok.sum())}")
    x, y = x[ok], y[:, ok]
    w = np.ones(len(x)) if weights is None else np.asarray(weights, float)[ok]
    w = w / w.sum()
    mx = w @ x  # (3,)
    my = np.einsum("n,knc->kc", w, y)  # (K, 3)
    h = np.einsum("n,ni,knj->kij", w, x - mx, y - my[:, None])  # (K, 3, 3)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.einsum("kji,kjl->kil", vt, np.transpose(u, (0, 2, 1)))))
    d = np.where(d == 0, 1.0, d)
    diag = np.stack([np.ones_like(d), np.ones_like(d), d], -1)  # (K, 3)
    r = np.einsum("kji,kj,klj->kil", vt, diag, u)  # V diag U^T
    t = my - np.einsum("kij,j->ki", r, mx)
    return r, t


def rigid_deltas(points: np.ndarray, rotations: np.ndarray, translations: np.ndarray,
                 weight: np.ndarray | float = 1.0) -> np.ndarray:
    """(K, n, 3) deltas w (R q + t - q) of (n, 3) points under (K, 3, 3), (K, 3) motions;
    ``weight`` (n,) or scalar (1 = rigid)."""
    q = np.asarray(points, float)
    moved = np.matmul(q[None], np.transpose(rotations, (0, 2, 1))) + translations[:, None, :]
    w = np.broadcast_to(np.asarray(weight, float), (len(q),))
    return (moved - q[None]) * w[None, :, None]


@dataclass
class TeethTargets:
    """Per-control deltas of the dental parts: upper (K, n_u, 3), lower (K, n_l, 3), tongue
    (K, n_t, 3), and the lower-jaw motions rotations (K, 3, 3), translations (K, 3)."""

    upper: np.ndarray
    lower: np.ndarray
    tongue: np.ndarray
    rotations: np.ndarray
    translations: np.ndarray


def teeth_targets(upper_vertices: np.ndarray, lower_vertices: np.ndarray,
                  tongue_vertices: np.ndarray, jaw_landmarks_neutral: np.ndarray,
                  jaw_landmarks_per_control: np.ndarray,
                  upper_landmarks_neutral: np.ndarray | None = None,
                  upper_landmarks_per_control: np.ndarray | None = None,
                  controls: tuple[str, ...] | list[str] | None = None) -> TeethTargets:
    """Rigid dental motion for K controls (App. C, dental motion).

    Args:
        upper_vertices, lower_vertices, tongue_vertices: (n, 3) neutral positions.
        jaw_landmarks_neutral: (N, 3) neutral lower-jaw landmarks (``LOWER_JAW_LANDMARKS``).
        jaw_landmarks_per_control: (K, N, 3) the same landmarks after each control.
        upper_landmarks_neutral, upper_landmarks_per_control: optional (M, 3), (K, M, 3)
            upper-face landmarks; when given, the upper teeth follow their rigid motion (a
            control that moves the whole head), otherwise they do not move.
        controls: optional (K,) ICT names of the controls. When given, only ``JAW_CONTROLS``
            move the lower teeth and tongue (their Kabsch motion); the others leave them fixed
            (identity), as ICT does. Without it every control gets its Kabsch motion, as the
            paper writes it. The rig should pass it (see ``JAW_CONTROLS`` for why).
    """
    r, t = jaw_transforms(jaw_landmarks_neutral, jaw_landmarks_per_control)
    k = len(r)
    if controls is not None:
        if len(controls) != k:
            raise ValueError(f"{len(controls)} control names for {k} controls")
        still = ~np.isin(np.asarray(controls, dtype=object), JAW_CONTROLS)
        r[still], t[still] = np.eye(3), 0.0
    if upper_landmarks_neutral is not None and upper_landmarks_per_control is not None:
        ru, tu = jaw_transforms(upper_landmarks_neutral, upper_landmarks_per_control)
        upper = rigid_deltas(upper_vertices, ru, tu)
    else:
        upper = np.zeros((k, len(upper_vertices), 3))
    return TeethTargets(upper=upper, lower=rigid_deltas(lower_vertices, r, t),
                        tongue=rigid_deltas(tongue_vertices, r, t), rotations=r, translations=t)


def jaw_landmark_points(vertices: np.ndarray, faces: np.ndarray, landmarks: LandmarkSet,
                        deltas: np.ndarray | None = None,
                        ids: tuple[int, ...] = LOWER_JAW_LANDMARKS,
                        exclude_vertices: np.ndarray | None = None) -> np.ndarray:
    """Lower-jaw landmark positions on the welded mesh, from the anchors: (N, 3) neutral, or
    (K, N, 3) when (K, V, 3) ``deltas`` are given (the predicted controls).

    ``exclude_vertices``: (n,) welded ids (e.g. ``OralParts.vertices``) whose faces do not
    count: a landmark anchored there (a lower-lip ray that hit a tooth) is NaN, and Kabsch
    skips it. Without this, ICT's lm14/lm87 sit on the fixed upper incisors and the coupling
    error grows from ~3 mm to ~11 mm."""
    from toporig_cli.landmarks.schema import evaluate_anchors

    idx = list(ids)
    face, bary = landmarks.face[idx].copy(), landmarks.bary[idx]
    if exclude_vertices is not None and len(exclude_vertices):
        bad = np.zeros(len(vertices), bool)
        bad[np.asarray(exclude_vertices, np.int64)] = True
        ok = face >= 0
        face[ok & bad[faces[np.where(ok, face, 0)]].any(1)] = -1
    if deltas is None:
        return evaluate_anchors(vertices, faces, face, bary)
    return evaluate_anchors(vertices[None] + deltas, faces, face, bary)


def tongue_out_target(tongue_vertices: np.ndarray, up: np.ndarray, forward: np.ndarray,
                      lip_front: np.ndarray | None = None, protrusion: float | None = None
                      ) -> np.ndarray:
    """ARKit tongueOut: the tongue translates forward and a little down, out of the mouth.

    Args:
        tongue_vertices: (n, 3) neutral tongue positions.
        up, forward: (3,) head axes.
        lip_front: (3,) a point on the front of the lips (e.g. lm0); the tongue tip goes
            ``protrusion`` beyond it.
        protrusion: default 0.35 x the tongue's length along forward.
    Returns:
        (n, 3) deltas: forward * d - up * 0.15 d with d = (lip_front - tip) . forward +
        protrusion (or 0.8 x the tongue length without ``lip_front``).
    """
    from toporig_cli.rig.procedural_mouth import head_axes

    q = np.asarray(tongue_vertices, float)
    if len(q) == 0:
        return np.zeros((0, 3))
    _, u, f = head_axes(up, forward)
    along = q @ f
    length = float(along.max() - along.min())
    extra = 0.35 * length if protrusion is None else float(protrusion)
    if lip_front is not None and np.isfinite(lip_front).all():
        d = float(np.asarray(lip_front) @ f - along.max()) + extra
    else:
        d = 0.8 * length
    d = max(d, 0.0)
    return np.tile(d * f - 0.15 * d * u, (len(q), 1))


def skin_follow(points: np.ndarray, skin: np.ndarray, skin_ids: np.ndarray, width: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """How an inserted mouth bag (N, 3) follows the lips it is tucked behind: the nearest skin
    vertex of each point (welded ids from ``skin_ids``, positions ``skin`` (S, 3)) and a weight
    exp(-(d / (0.15 width))^2) by the distance to it (``width``: mouth-corner distance). Points
    at the lips move with them (a smile stretches the corners past where a still bag would
    show), deep ones keep the jaw's rigid motion. Returns (N,) int64 ids and (N,) weights."""
    d, j = cKDTree(skin).query(points)
    return skin_ids[j], np.exp(-(d / (0.15 * max(width, 1e-9))) ** 2)
