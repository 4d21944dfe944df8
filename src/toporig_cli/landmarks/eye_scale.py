"""Big-eyed heads: their eye regions shrunk to human proportions, for the detector to look at.

MediaPipe places a face with human proportions in mind. On a caricature whose eyeballs are
half as large again as a person's, with lids and brows swollen around them, it draws the eye
contours too small and the brows a centimetre too low, and the template fitted onto those
landmarks keeps them there (detection suite, eye-bulge caricatures: brows 7-12 mm off).

When the head has separate eyeballs (a roughly spherical component behind each detected eye
ring) whose radius is more than ``BIG_EYES`` of the distance between their centres, each
eye's surroundings are shrunk radially about its centre (``shrink_eyes``) until the eyeball
has ``HUMAN_EYES`` of that distance. The head is detected again, and fitted, in that shape;
its landmarks keep their triangle and barycentrics, so they land on the same spots of the
input's own surface. Heads without separate eyeballs, or with eyes of a human size, are left
as they are.

Measured on the detection suite's ICT identities: eyeball radius / centre distance 0.23-0.26
(median 0.252) on plain heads, 0.37-0.42 on the eye-bulge caricatures.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toporig_cli.core.geometry import fit_sphere
from toporig_cli.core.weld import face_components
from toporig_cli.landmarks.detect import LEFT_EYE_RING, RIGHT_EYE_RING

HUMAN_EYES = 0.252
"""Eyeball radius per distance between the eyeball centres of a person (ICT identities)."""
BIG_EYES = 0.30
"""Above this ratio the eye regions are shrunk before detection."""
MIN_EYE_VERTICES = 12
SPHERE_RMS = 0.06
"""A component is an eyeball when a sphere fits it to this fraction of its radius."""


BALL_DEPTH = 0.8
"""An eyeball is at least this x its radius deep along its thinnest direction (a hemisphere is
1.0): a lash card or a lid shell lies on a sphere too, but is thin."""


def _thickness(points: np.ndarray) -> float:
    """Extent of (n, 3) points along their thinnest principal direction."""
    centred = points - points.mean(0)
    axis = np.linalg.svd(centred, full_matrices=False)[2][-1]
    return float(np.ptp(centred @ axis))


@dataclass(frozen=True)
class Eyeballs:
    """The two eyeball spheres (right eye first, as MediaPipe's rings) of a head.

    Attributes:
        centers: (2, 3) sphere centres; radii: (2,) radii, in the head's units.
    """

    centers: np.ndarray
    radii: np.ndarray

    @property
    def ratio(self) -> float:
        """Mean radius per distance between the centres."""
        return float(self.radii.mean() / np.linalg.norm(self.centers[0] - self.centers[1]))


def find_eyeballs(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray
                  ) -> Eyeballs | None:
    """The largest sphere-like component near each detected eye ring of ``points`` (478, 3):
    centre within 1.5 ring widths of the ring's centre and nearer it than the other ring's,
    radius at most 1.5 ring widths. None unless both eyes have one."""
    verts = np.asarray(vertices, np.float64)
    comp = face_components(len(verts), np.asarray(faces, np.int64))
    sizes = np.bincount(comp)
    rings = [points[ring][np.isfinite(points[ring]).all(1)]
             for ring in (RIGHT_EYE_RING, LEFT_EYE_RING)]
    if min(len(rp) for rp in rings) < 4:
        return None
    ring_centers = np.array([rp.mean(0) for rp in rings])
    found = []
    for side, rp in enumerate(rings):
        center, width = ring_centers[side], float(np.ptp(rp, axis=0).max())
        other = ring_centers[1 - side]
        best = None
        near = np.unique(comp[np.linalg.norm(verts - center, axis=1) < width])
        for k in near[sizes[near] >= MIN_EYE_VERTICES]:
            pts = verts[comp == k]
            c, r, rms = fit_sphere(pts)
            off = np.linalg.norm(c - center)
            ball = 0 < r <= 1.5 * width and rms <= SPHERE_RMS * r \
                and _thickness(pts) >= BALL_DEPTH * r
            if ball and off <= 1.5 * width and off < np.linalg.norm(c - other) \
                    and (best is None or r > best[1]):
                best = (c, r)
        if best is None:
            return None
        found.append(best)
    return Eyeballs(np.array([c for c, _ in found]), np.array([r for _, r in found]))


def shrink_eyes(vertices: np.ndarray, eyes: Eyeballs) -> np.ndarray:
    """(V, 3) ``vertices`` with each eye's surroundings scaled about its centre by
    ``1 + b exp(-d^2 / 2 r^2)`` (r its radius, d the distance to the centre), b chosen so the
    eyeball itself ends at ``HUMAN_EYES`` of the centres' distance. The radial map is monotonic
    for b > -1, so the surface never folds."""
    out = np.array(vertices, np.float64)
    want = HUMAN_EYES * float(np.linalg.norm(eyes.centers[0] - eyes.centers[1]))
    for center, radius in zip(eyes.centers, eyes.radii):
        b = max((want / radius - 1.0) * np.exp(0.5), -0.9)
        d = out - center
        g = np.exp(-np.einsum("vc,vc->v", d, d) / (2.0 * radius * radius))
        out += b * g[:, None] * d
    return out


def human_eyed(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray
               ) -> tuple[np.ndarray, Eyeballs] | None:
    """``shrink_eyes`` of a head whose eyeballs (``find_eyeballs``) are bigger than
    ``BIG_EYES``, with them; None for any other head."""
    eyes = find_eyeballs(vertices, faces, points)
    if eyes is None or eyes.ratio <= BIG_EYES:
        return None
    return shrink_eyes(vertices, eyes), eyes
