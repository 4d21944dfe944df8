"""Lids follow the gaze: ICT's eyeLook skin deltas, scaled to the rotation the rig applies.

The prior carries ICT's 8 eyeLook shapes onto the head as (V, 3) skin deltas at ICT's own
angle. The eyeball turns by ``--gaze-max-deg`` at weight 1 (``rig.gaze``), so the lid motion is
scaled linearly by applied angle / ``ICT_EYELOOK_DEG``; the eyeball's own vertices get no skin
motion (they turn rigidly); and no lid vertex that was outside the eye at neutral ends inside
the turned eye at full weight: offenders are pushed out radially to the eye's surface.
A shut blink wraps its lid over its eye, still or drawn back by the blink's recess
(``rig.blinks``), instead (``blink_clear_of_eyes``): every lid vertex, and the margin tucked
against the eyeball at neutral where no lid skin covers it when shut, ends outside the eye's
ray-cast surface, the push spread smoothly over the lid, so no cornea bulge shows through a
hole in it.

The eye's surface in a direction w from its centre is the largest distance among the eye's
points (its welded layers and added parts) whose directions are nearest w (``SURFACE_K``), so
a cornea bulge counts and turns with the eye.

Dimension letters: V welded vertices, n candidate lid vertices, m eye points.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree

from toporig_cli.rig.eyes import Eye
from toporig_cli.rig.gaze import DEFAULT_GAZE_MAX_DEG, gaze_targets

ICT_EYELOOK_DEG = 25.0
"""The gaze angle ICT's eyeLook shapes stand for at weight 1. ICT moves no eyeball vertex in
them, so it is read off the lids: in eyeLookDown the upper-lid margin (68-landmarks 37/38 and
43/44) turns 24.8 deg about the fitted eyeball centre, and the upper lid follows the globe
about 1:1 in downgaze. The other shapes are taken at the same angle; their lids then follow
with the gains human lids show (eyeLookUp: upper lid 12.1 deg, gain 0.5; In/Out: lids shift
7-8 deg sideways, gain 0.3)."""
SURFACE_K = 8
NEIGHBOURHOOD = 1.6
"""Lid vertices are checked within this many eyeball radii of the centre."""
TRIANGLE_SAMPLES = np.array([(i, j, 6 - i - j) for i in range(7) for j in range(7 - i)],
                            float) / 6.0
"""Barycentric points where a lid triangle is checked against the eye (a grid of 28, corners
and edges included)."""
TRIANGLE_PASSES = 3
CLEARANCE = 0.03
"""Eyeball radii a pushed lid triangle is kept off the eye's surface."""
INSIDE_TOLERANCE = 0.02
"""Vertices deeper than this (in radii) inside the eye at neutral are behind it (a socket, an
occlusion layer) and are not pushed out of a turned eye."""
TUCKED = 0.1
"""A blinking lid's vertices as deep as this (in radii) inside the eye at neutral are its margin
tucked against the eyeball: wrapped over the eye when the shut lid leaves them uncovered
(``exposed``), left behind the lid skin otherwise (a lining); deeper ones are behind the eye."""
WRAP_PASSES = 4
"""Passes spreading a blink's push over the lid (``_shrink_wrap``); each reaches one ring."""


def _surface(points: np.ndarray, center: np.ndarray):
    rel = points - center
    dist = np.linalg.norm(rel, axis=1)
    tree = cKDTree(rel / np.maximum(dist, 1e-12)[:, None])
    k = min(SURFACE_K, len(points))

    def radius(dirs: np.ndarray) -> np.ndarray:
        _, idx = tree.query(dirs, k=k)
        return dist[np.asarray(idx).reshape(len(dirs), k)].max(1)

    return radius


def eye_points(eye: Eye, vertices: np.ndarray) -> np.ndarray:
    """(m, 3) everything that turns with the eye: its welded vertices and added parts."""
    return np.concatenate([vertices[eye.vertices]] + [x.positions for x in eye.extras])


def eye_triangles(eye: Eye, faces: np.ndarray, num_vertices: int) -> np.ndarray:
    """(t, 3) the eye's triangles, indexing ``eye_points``: the welded ``faces`` (F, 3) among
    its vertices, then its added parts'."""
    local = np.full(num_vertices, -1, np.int64)
    local[eye.vertices] = np.arange(len(eye.vertices))
    tris = [local[faces[(local[faces] >= 0).all(1)]]]
    offset = len(eye.vertices)
    for x in eye.extras:
        tris.append(np.asarray(x.triangles, np.int64) + offset)
        offset += len(x.positions)
    return np.concatenate(tris)


def ray_cast_surface(points: np.ndarray, tris: np.ndarray, center: np.ndarray):
    """The eye's outermost surface distance from ``center`` in unit directions, by rays cast
    inward from outside the eye onto its triangles (exact where ``_surface``'s nearest-direction
    maximum smears a cornea bulge over the lids beside it); ``_surface`` where a ray misses."""
    from toporig_cli.landmarks.render import RayTarget

    coarse = _surface(points, center)
    if len(tris) == 0:
        return coarse
    target = RayTarget(points, tris)
    far = 3.0 * float(np.linalg.norm(points - center, axis=1).max())

    def radius(dirs: np.ndarray) -> np.ndarray:
        face, _, hit = target.intersect(center + far * dirs, -dirs)
        ok = face >= 0
        out = np.empty(len(dirs))
        out[ok] = np.linalg.norm(hit[ok] - center, axis=1)
        out[~ok] = coarse(dirs[~ok])
        return out

    return radius


def lid_follow_targets(skin_deltas: dict[str, np.ndarray], eyes: Sequence[Eye],
                       vertices: np.ndarray, up: np.ndarray, forward: np.ndarray,
                       max_deg: dict[str, float] | None = None, *,
                       ict_deg: float = ICT_EYELOOK_DEG,
                       rigid: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The skin motion of each eyeLook control.

    Args:
        skin_deltas: {"eyeLookDown_L": (V, 3), ...} ICT's eyeLook deltas carried onto the head
            (at ICT's angle ``ict_deg``); missing controls get no skin motion.
        eyes: the head's eyes (``rig.eyes.find_eyes``); each control's lids are kept out of the
            eye on its side, turned as ``gaze.gaze_targets`` turns it.
        vertices: (V, 3) welded neutral positions.
        up, forward: (3,) head axes.
        max_deg: the applied angles ({"up", "down", "in", "out"}, as ``--gaze-max-deg``).
        rigid: (r,) more welded ids without skin motion (e.g. the input's teeth).
    Returns:
        {control: (V, 3) float32 skin deltas}: scaled by applied / ICT angle, zero on every
        eye's vertices and ``rigid``, lids pushed out of the turned eye.
    """
    limits = {**DEFAULT_GAZE_MAX_DEG, **(max_deg or {})}
    v = np.asarray(vertices, float)
    still_ids = still_ids_of(eyes, rigid)
    by_side = {e.suffix: e for e in eyes}
    out = {}
    for name, delta in skin_deltas.items():
        word = name[len("eyeLook"):-2].lower()
        d = np.asarray(delta, float) * (limits[word] / ict_deg)
        d[still_ids] = 0.0
        eye = by_side.get(name[-2:])
        if eye is not None:
            _push_out(d, eye, v, _turn(eye, v, up, forward, limits, name), still_ids)
        out[name] = d.astype(np.float32)
    return out


def blink_clear_of_eyes(deltas: dict[str, np.ndarray], eyes: Sequence[Eye],
                        vertices: np.ndarray, faces: np.ndarray,
                        rigid: np.ndarray | None = None,
                        shifts: dict[str, np.ndarray] | None = None) -> dict[str, np.ndarray]:
    """The blinks' (or any still-eyed control's) skin deltas {name ending _L/_R: (V, 3)} with
    the lid wrapped over that side's eye, still or translated by ``shifts`` {name: (3,)} (a
    blink's recess, ``rig.blinks``), at full weight (``_shrink_wrap``, then
    ``_push_triangles``): a blink lengthened for wide eyes (``prior.lids``) must not bring the
    eyeball, or a cornea bulge, through the lid."""
    v = np.asarray(vertices, float)
    still_ids = still_ids_of(eyes, rigid)
    by_side = {e.suffix: e for e in eyes}
    out = {}
    for name, delta in deltas.items():
        d = np.array(delta, float)
        eye = by_side.get(name[-2:])
        if eye is not None:
            turn = _turn(eye, v, None, None, {}, name)
            if shifts and name in shifts:
                turn = turn + np.asarray(shifts[name], float)
            _push_out(d, eye, v, turn, still_ids, faces)
        out[name] = d.astype(np.float32)
    return out


def still_ids_of(eyes: Sequence[Eye], rigid: np.ndarray | None) -> np.ndarray:
    """Sorted welded ids that get no skin motion: every eye's vertices and ``rigid``."""
    still = [e.vertices for e in eyes] + ([np.asarray(rigid, np.int64)] if rigid is not None
                                          else [])
    return np.unique(np.concatenate(still)).astype(np.int64) if still else np.zeros(0, np.int64)


def _turn(eye: Eye, v: np.ndarray, up: np.ndarray, forward: np.ndarray,
          limits: dict[str, float], name: str) -> np.ndarray:
    """(m, 3) the motion of the eye's points under control ``name`` (zero unless a gaze
    control)."""
    if not name.startswith("eyeLook"):
        return np.zeros((len(eye_points(eye, v)), 3))
    return gaze_targets(eye_points(eye, v), eye.center, eye.radius, eye.iris_center, up,
                        forward, limits, side=eye.side)[name]


def _clearance(d: np.ndarray, eye: Eye, v: np.ndarray, turn: np.ndarray,
               still_ids: np.ndarray, tris: np.ndarray | None = None):
    """Candidate lid vertices near the eye (n,), their unit directions after the motion (n, 3),
    their gaps to the eye's surface at neutral and to the eye moved by ``turn`` (m, 3) after
    it (n,) each, and the moved surface's radius function; with the eye's triangles ``tris``
    (``eye_triangles``) the surface is ray-cast (``ray_cast_surface``)."""
    c, r = eye.center, eye.radius
    pts = eye_points(eye, v)
    if tris is None:
        neutral, turned = _surface(pts, c), _surface(pts + turn, c)
    else:
        neutral, turned = ray_cast_surface(pts, tris, c), ray_cast_surface(pts + turn, tris, c)
    cand = np.setdiff1d(np.flatnonzero(np.linalg.norm(v - c, axis=1) < NEIGHBOURHOOD * r),
                        still_ids)
    rel0 = v[cand] - c
    rel1 = rel0 + d[cand]
    n0, n1 = np.linalg.norm(rel0, axis=1), np.linalg.norm(rel1, axis=1)
    w0, w1 = rel0 / np.maximum(n0, 1e-12)[:, None], rel1 / np.maximum(n1, 1e-12)[:, None]
    gap0 = n0 - neutral(w0) if len(cand) else n0
    gap1 = n1 - turned(w1) if len(cand) else n1
    return cand, w1, gap0, gap1, turned


def _push_out(d: np.ndarray, eye: Eye, v: np.ndarray, turn: np.ndarray,
              still_ids: np.ndarray, faces: np.ndarray | None = None) -> None:
    """Move, in place, the lid vertices of ``d`` (V, 3) that end inside the eye moved by
    ``turn``; with ``faces`` (F, 3), against the eye's ray-cast surface, then the corners of lid
    triangles whose inside the eye comes through (``_push_triangles``)."""
    if len(eye_points(eye, v)) < 4:
        return
    tris = None if faces is None else eye_triangles(eye, faces, len(v))
    cand, w1, gap0, gap1, turned = _clearance(d, eye, v, turn, still_ids, tris)
    if faces is not None:
        r = eye.radius
        tucked = (gap0 < -INSIDE_TOLERANCE * r) & (gap0 >= -TUCKED * r)
        tucked[tucked] = exposed(v + d, faces, cand[tucked], w1[tucked], r)
        lid = cand[(gap0 >= -INSIDE_TOLERANCE * r) | tucked]
        _shrink_wrap(d, eye, v, lid, turned, faces)
        _push_triangles(d, eye, v, lid, turned, faces)
        return
    need = np.minimum(gap0, 0.0)
    bad = (gap0 >= -INSIDE_TOLERANCE * eye.radius) & (gap1 < need)
    if bad.any():
        target = eye.center + w1[bad] * (turned(w1[bad]) + need[bad])[:, None]
        d[cand[bad]] = target - v[cand[bad]]


def exposed(moved: np.ndarray, faces: np.ndarray, ids: np.ndarray, dirs: np.ndarray,
             radius: float) -> np.ndarray:
    """(n,) bool: which of the vertices ``ids`` of the ``moved`` (V, 3) skin have no skin over
    them along their unit directions from the eye's centre ``dirs`` (n, 3) within one eyeball
    radius: a lid margin that slid over the eye uncovered, not a lining behind the lid."""
    from toporig_cli.landmarks.render import RayTarget

    if not len(ids):
        return np.zeros(0, bool)
    start = moved[ids] + 0.02 * radius * dirs
    # only triangles that reach within one radius of a start can cover it: the ray caster is
    # built on those (a tenth of a 100k-face head), the answer unchanged
    centre = start.mean(0)
    reach = np.linalg.norm(start - centre, axis=1).max() + radius
    tri = moved[faces]
    mid = tri.mean(1)
    size = np.linalg.norm(tri - mid[:, None], axis=2).max(1)
    near = np.linalg.norm(mid - centre, axis=1) - size <= reach
    if not near.any():
        return np.ones(len(ids), bool)
    face, _, hit = RayTarget(moved, faces[near]).intersect(start, dirs)
    covered = face >= 0
    covered[covered] = np.linalg.norm(hit[covered] - start[covered], axis=1) < radius
    return ~covered


def _shrink_wrap(d: np.ndarray, eye: Eye, v: np.ndarray, lid: np.ndarray, turned,
                 faces: np.ndarray) -> None:
    """Push the ``lid`` vertices of ``d`` (V, 3) out radially, in place, until each ends
    ``CLEARANCE`` radii outside the moved eye (radius function ``turned``). The push is spread
    over the lid (``WRAP_PASSES`` of max(needed, one-ring mean), the other vertices held at
    zero), so a lid closing over a cornea bulge forms one smooth cap, not a ridge of spikes."""
    from scipy.sparse import coo_matrix

    if not len(lid):
        return
    c, r = eye.center, eye.radius
    rel = v[lid] + d[lid] - c
    dist = np.linalg.norm(rel, axis=1)
    w = rel / np.maximum(dist, 1e-12)[:, None]
    need = np.maximum(turned(w) + CLEARANCE * r - dist, 0.0)
    if not need.any():
        return
    local = np.full(len(v), -1, np.int64)
    local[lid] = np.arange(len(lid))
    a, b = faces[:, [0, 1, 2]].ravel(), faces[:, [1, 2, 0]].ravel()
    rows, cols = np.r_[a, b], np.r_[b, a]
    keep = local[rows] >= 0
    rows, cols = rows[keep], cols[keep]
    deg = np.bincount(local[rows], minlength=len(lid)).astype(float)
    inner = local[cols] >= 0
    mean = coo_matrix((1.0 / np.maximum(deg[local[rows[inner]]], 1.0),
                       (local[rows[inner]], local[cols[inner]])),
                      shape=(len(lid), len(lid))).tocsr()
    push = need.copy()
    for _ in range(WRAP_PASSES):
        push = np.maximum(need, mean @ push)
    d[lid] += w * push[:, None]


def _push_triangles(d: np.ndarray, eye: Eye, v: np.ndarray, lid: np.ndarray, turned,
                    faces: np.ndarray) -> None:
    """Push out, in place, the corners of triangles of ``lid`` vertices whose sample points
    (``TRIANGLE_SAMPLES``) end inside the moved eye (radius function ``turned``), by the deepest
    sample's depth plus ``CLEARANCE`` radii, a few passes."""
    is_lid = np.zeros(len(v), bool)
    is_lid[lid] = True
    tris = faces[is_lid[faces].all(1)]
    if not len(tris):
        return
    c = eye.center
    for _ in range(TRIANGLE_PASSES):
        p = np.einsum("sj,tjc->tsc", TRIANGLE_SAMPLES, (v + d)[tris]) - c  # (T, S, 3)
        dist = np.linalg.norm(p, axis=2)
        dirs = (p / np.maximum(dist, 1e-12)[..., None]).reshape(-1, 3)
        depth = (turned(dirs).reshape(dist.shape) - dist).max(1) + CLEARANCE * eye.radius
        hit = depth > CLEARANCE * eye.radius
        if not hit.any():
            return
        push = np.zeros(len(v))
        np.maximum.at(push, tris[hit].ravel(), np.repeat(depth[hit], 3))
        ids = np.flatnonzero(push > 0)
        rel = v[ids] + d[ids] - c
        d[ids] += rel / np.maximum(np.linalg.norm(rel, axis=1), 1e-12)[:, None] \
            * push[ids, None]


def lid_penetration(skin_deltas: np.ndarray, eye: Eye, vertices: np.ndarray, up: np.ndarray,
                    forward: np.ndarray, max_deg: dict[str, float] | None, name: str
                    ) -> float:
    """How deep (in eyeball radii) the deepest vertex that was outside the eye at neutral ends
    inside the eye turned for ``name`` (still for a control other than gaze) under (V, 3)
    ``skin_deltas`` (0: none inside)."""
    limits = {**DEFAULT_GAZE_MAX_DEG, **(max_deg or {})}
    v = np.asarray(vertices, float)
    _, _, gap0, gap1, _ = _clearance(np.asarray(skin_deltas, float), eye, v,
                                     _turn(eye, v, up, forward, limits, name), eye.vertices)
    depth = np.maximum(-gap1[gap0 >= 0], 0.0)
    return float(depth.max() / eye.radius) if depth.size else 0.0
