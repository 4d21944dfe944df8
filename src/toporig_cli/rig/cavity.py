"""Is an inserted part behind the skin? Ray casts from the part's points toward the viewers.

A rig must not change how the neutral head looks: an inserted eyeball or inner mouth may only be
seen through an opening of the face (between the lids, between the lips). A point of a part is
*exposed* when, for some view direction d of a cone around the head's forward axis, the ray
from the point along d leaves without hitting the skin and does not pass through an opening.
Openings are closed loops of world points (landmark lid/lip contours, rims of holes in the
skin); a ray passes through one when it crosses the loop's membrane (a fan from the loop's
centroid), so a point may be seen only from behind an opening, never standing out of it (an
eyeball bulging through a sculpted eye's surface, teeth between closed lips).

Dimension letters: N points, D view directions, M points of one opening loop, V/F skin.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from toporig_cli.landmarks.render import RayTarget
from toporig_cli.prior.fit import boundary_edges

INNER_LIP_LOOP = (78, 191, 80, 81, 82, 13, 312, 311, 310, 415, 308, 324, 318, 402, 317, 14, 87,
                  178, 88, 95)
EYE_LOOPS = ((33, 246, 161, 160, 159, 158, 157, 173, 133, 155, 154, 153, 145, 144, 163, 7),
             (263, 466, 388, 387, 386, 385, 384, 398, 362, 382, 381, 380, 374, 373, 390, 249))
"""MediaPipe's inner-lip and lid-margin loops, in order (FACEMESH_LIPS / RIGHT_EYE / LEFT_EYE;
``EYE_LOOPS[k]`` belongs to ``rig.eyes.EYE_LANDMARKS[k]``): the openings of the face."""
OUTER_LIP_FOR_INNER = dict(zip(INNER_LIP_LOOP, (61, 185, 40, 39, 37, 0, 267, 269, 270, 409, 291,
                                                375, 321, 405, 314, 17, 84, 181, 91, 146)))
"""The outer-lip landmark across the red of the lip from each inner-lip one."""

VIEW_CONE_DEG = (12.0, 25.0)
"""Half-angles of the two rings of view directions around forward (6 each, plus forward
itself): the contact sheet's camera sees the face within ~10 deg, a 3/4 turn in a viewer
within ~25 deg."""

LOOP_MIN_FOUND = 0.6
"""Share of a landmark loop's points that must be found for it to outline an opening."""

LEAK_OFFSET = 1e-4
"""Offset of the neighbour rays, in skin bounding-box diagonals (0.03 mm on a 30 cm head)."""

FRONT_SLACK = 0.05
"""Room left around the points asked about, in skin extents along forward, when the skin is cut
down to the triangles their view rays can reach (``Skin.front``): the mouth fit's other
set-backs and narrowings then reuse the same cut."""


def view_directions(forward: np.ndarray, up: np.ndarray, cone_deg: Sequence[float] = VIEW_CONE_DEG,
                    per_ring: int = 6) -> np.ndarray:
    """(D, 3) unit directions toward the viewers: forward and rings around it."""
    f = np.asarray(forward, float) / np.linalg.norm(forward)
    a = np.cross(up, f)
    a /= np.linalg.norm(a)
    b = np.cross(f, a)
    dirs = [f]
    for k, deg in enumerate(cone_deg):
        t = np.radians(deg)
        phase = np.pi / per_ring * k
        for phi in phase + np.arange(per_ring) * 2 * np.pi / per_ring:
            dirs.append(np.cos(t) * f + np.sin(t) * (np.cos(phi) * a + np.sin(phi) * b))
    return np.asarray(dirs)


def landmark_loop(points: np.ndarray, loop: Sequence[int]) -> np.ndarray:
    """(M, 3) the found points of one landmark loop, in order, or (0, 3) when fewer than
    ``LOOP_MIN_FOUND`` of them were found. A detector's ray through a gap between the lips
    finds no lip: a missing inner-lip point is replaced by its outer-lip counterpart
    (``OUTER_LIP_FOR_INNER``), so the loop still spans the gap; other missing points are
    left out."""
    p = np.asarray(points, float)[list(loop)].copy()
    ok = np.isfinite(p).all(1)
    outer = np.asarray(points, float)[[OUTER_LIP_FOR_INNER.get(i, i) for i in loop]]
    use = ~ok & np.isfinite(outer).all(1)
    p[use], ok = outer[use], ok | use
    return p[ok] if ok.mean() >= LOOP_MIN_FOUND else np.zeros((0, 3))


def membrane(loops: Sequence[np.ndarray]) -> RayTarget | None:
    """The openings spanned by fans from each (M, 3) loop's centroid, for ray casting."""
    verts, faces, n = [], [], 0
    for loop in loops:
        m = len(loop)
        verts += [loop, loop.mean(0)[None]]
        ring = n + np.arange(m)
        faces.append(np.c_[ring, np.roll(ring, -1), np.full(m, n + m)])
        n += m + 1
    return RayTarget(np.concatenate(verts), np.concatenate(faces)) if faces else None


@dataclass
class Skin:
    """The occluding surface and where it may be seen through.

    Attributes:
        target: the skin (all of the input mesh) prepared for ray casting.
        directions: (D, 3) unit view directions (``view_directions``).
        openings: closed (M, 3) world loops a part may be seen through.
        membranes: the openings' fans (``membrane``), None without openings.
    """

    target: RayTarget
    directions: np.ndarray
    openings: list[np.ndarray]
    membranes: RayTarget | None = None
    fronts: list[tuple[tuple[np.ndarray, np.ndarray], RayTarget | None]] = field(
        default_factory=list)
    """The cuts made by ``front``, ((lo, hi) box in (forward, side, side) coordinates, target),
    shared with ``with_openings``' skins."""

    @classmethod
    def of(cls, vertices: np.ndarray, faces: np.ndarray, up: np.ndarray, forward: np.ndarray,
           openings: Sequence[np.ndarray] = ()) -> Skin:
        return cls(RayTarget(vertices, faces), view_directions(forward, up), []).with_openings(
            openings)

    def with_openings(self, openings: Sequence[np.ndarray]) -> Skin:
        """The same skin (its ray caster shared) with other openings."""
        loops = [np.asarray(o, float) for o in openings if len(o) >= 3]
        return Skin(self.target, self.directions, loops, membrane(loops), self.fronts)

    def exposed(self, points: np.ndarray, first: bool = False) -> np.ndarray:
        """(N,) bool: points that some viewer sees in front of the skin, outside the openings.

        A ray counts as escaping only when two parallel neighbours (``LEAK_OFFSET`` of the
        skin's size aside) escape too: single-precision rays slip through shared edges of a
        closed surface now and then. ``first``: stop at the first view direction that sees
        any (enough to reject a candidate fit)."""
        pts = np.asarray(points, float)
        out = np.zeros(len(pts), bool)
        if len(pts) == 0:
            return out
        skin = self.front(pts, self.leak)
        for d in self.directions:
            if first and out.any():
                break
            a, b = _plane_axes(d)
            free = _escapes(skin, pts, d)
            for shift in (a, b):
                idx = np.flatnonzero(free)
                free[idx] = _escapes(skin, pts[idx] + self.leak * shift, d)
            idx = np.flatnonzero(free & ~out)
            if len(idx) == 0:
                continue
            if self.membranes is not None:
                idx = idx[_escapes(self.membranes, pts[idx], d)]
            out[idx] = True
        return out

    @cached_property
    def leak(self) -> float:
        """The neighbour rays' offset: ``LEAK_OFFSET`` of the skin's bounding-box diagonal."""
        return LEAK_OFFSET * float(np.linalg.norm(np.ptp(self.target.vertices, axis=0)))

    def front(self, points: np.ndarray, margin: float = 0.0) -> RayTarget | None:
        """The skin's triangles that a ray from ``points`` (N, 3), or from within ``margin`` of
        them, along a view direction may hit, None when there are none. Such a ray only goes
        forward (``directions[0]``), and sideways at most tan(cone) per unit forward: a
        triangle entirely behind the points, or too far beside them for how far in front it
        is, cannot stop it. On a 100k-face head, the rays from an inner mouth reach 14% of
        it. Cuts are kept in ``fronts``, each made around its points with ``FRONT_SLACK`` to
        spare."""
        f = self.directions[0]
        cos = float((self.directions @ f).min())
        if cos <= 0.0:
            return self.target
        frame = np.stack([f, *_plane_axes(f)], 1)
        q = np.asarray(points, float) @ frame
        lo, hi = q.min(0) - margin, q.max(0) + margin
        for (c_lo, c_hi), target in self.fronts:
            if (c_lo <= lo).all() and (hi[1:] <= c_hi[1:]).all():
                return target
        tri = (self.target.vertices @ frame)[self.target.faces]
        spare = FRONT_SLACK * float(np.ptp(tri[..., 0]))
        lo, hi = lo - spare, hi + spare
        reach = np.sqrt(1.0 - cos * cos) / cos * (tri[..., 0].max(1) - lo[0])
        keep = reach >= 0.0
        for k in (1, 2):
            keep &= (tri[..., k].min(1) <= hi[k] + reach) & (tri[..., k].max(1) >= lo[k] - reach)
        target = RayTarget(self.target.vertices, self.target.faces[keep]) if keep.any() else None
        self.fronts.append(((lo, hi), target))
        return target


def _escapes(target: RayTarget | None, pts: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(N,) bool: rays from ``pts`` (N, 3) along ``d`` (3,) that miss ``target``."""
    if target is None or len(pts) == 0:
        return np.ones(len(pts), bool)
    return ~target.occluded(pts, np.broadcast_to(d, pts.shape))


def _plane_axes(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.cross(d, [1.0, 0, 0] if abs(d[0]) < 0.9 else [0, 1.0, 0])
    a /= np.linalg.norm(a)
    return a, np.cross(d, a)


def sample_points(positions: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(N + F, 3): a part's vertices and triangle centroids, the points ``Skin.exposed`` tests."""
    pos = np.asarray(positions, float)
    return np.concatenate([pos, pos[triangles].mean(1)]) if len(triangles) else pos


def boundary_loops(faces: np.ndarray) -> list[np.ndarray]:
    """Vertex ids of each closed loop of boundary edges (edges used by one face), in order
    along the loop. A vertex where two loops touch ends the walk there (the loop is kept as
    far as it got)."""
    edges = boundary_edges(faces)
    if len(edges) == 0:
        return []
    nbrs: dict[int, list[int]] = {}
    for a, b in np.concatenate([edges, edges[:, ::-1]]).tolist():  # boundary edges only
        nbrs.setdefault(a, []).append(b)
    seen: set[int] = set()
    loops = []
    for start in nbrs:
        if start in seen:
            continue
        loop, prev, cur = [start], -1, start
        seen.add(start)
        while True:
            nxt = [n for n in nbrs[cur] if n != prev and n not in seen]
            if not nxt:
                break
            prev, cur = cur, nxt[0]
            seen.add(cur)
            loop.append(cur)
        if len(loop) >= 3:
            loops.append(np.asarray(loop, np.int64))
    return loops


def mouth_hole(vertices: np.ndarray, faces: np.ndarray, components: np.ndarray,
               origin: np.ndarray, width: float, left: np.ndarray) -> np.ndarray:
    """(M,) vertex ids, in order, of the rim of the face surface's hole between the lips (the
    boundary loop of the largest component whose centre is within half a mouth width of the
    inner-lip midpoint ``origin``, the rim often lying inside the mouth behind the lips, and
    which is at most 1.5 mouth widths wide), or (0,)."""
    face_comp = np.argmax(np.bincount(components))
    for ids in boundary_loops(faces):
        p = vertices[ids]
        if (components[ids[0]] == face_comp and np.linalg.norm(p.mean(0) - origin) < 0.5 * width
                and np.ptp(p @ left) < 1.5 * width):
            return ids
    return np.zeros(0, np.int64)
