"""Blinks that shut (``shut_blinks``): a learned blink that leaves more than ``OPEN_LIMIT`` of
its eye showing at full weight, seen from the front, gets its upper lid rebuilt from the neutral
opening.

A carried blink leaves the eye open where the template's lid margin lands inside the head's
real opening: landmarks that sit too low on a remeshed bust, or an eye that opens wider than its
landmarks say (``benchmarks/results/eval_heads_generated/blink_closure_open.md``: 9 of 26 eyes
of the generated heads over 5%). Lengthening such a blink further makes spikes. The lid of a
real eye slides over the globe instead, so here each column of the neutral upper lid turns
about the eye's lateral axis through its centre by the angle between the opening's top and
bottom in that column: the margin comes down onto the lower margin, and every turned vertex
keeps its distance from the centre, so the lid stays outside the eye. The turn fades over
``LID_BAND`` radii above the margin, between ``FADE`` radii from the centre and toward the
centre's plane (``FRONT``), where the
learned blink takes over (the brow, the cheek). Where the eye still shows, the whole turn is
scaled up (``TURN_SCALES``).

The opening is measured by an orthographic front view of the eye (``VIEW_PX`` rays a side over
``VIEW_SPAN`` radii), whose first hits on the eye's own triangles are the eye seen.
``eval.lid_closure``, which judges the result, uses its own perspective camera framed on the
landmarks.

Dimension letters: K controls, V welded vertices, N rays, C columns.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from toporig_cli.prior.expressions import PriorConfig
from toporig_cli.rig.eyes import Eye

OPEN_LIMIT = 0.03
"""A blink leaving more than this share of its eye's neutral view showing is rebuilt."""
SHUT_SHARE = 0.005
TURN_SCALES = (1.0, 1.15, 1.3, 1.5)
"""A rebuilt blink's turn is scaled by these in turn until no more than ``SHUT_SHARE`` of its
eye shows."""
VIEW_PX = 128
VIEW_SPAN = 1.4
"""The front view: ``VIEW_PX`` x ``VIEW_PX`` rays over +-``VIEW_SPAN`` radii about the eye."""
MIN_SEEN = 0.005
"""An eye its neutral front view shows on fewer rays than this share (a hidden layer taken for
the eye) is left alone: its open share would be noise."""
COLUMN = 0.1
"""Width (radii) of the columns in which the opening's top and bottom are measured."""
LID_BAND = 1.5
"""Radii above the opening's top over which a column's turn fades to nothing."""
FADE = (1.4, 2.2)
"""Distances (radii) from the eye's centre between which the turn fades to nothing."""
CORNER = 0.15
"""Half the height (radii) over which the turn fades from the upper lid to the lower one where
the opening is narrower than that (the corners, where the lids meet: a hard cut there tore)."""
FRONT = (0.3, -0.1)
"""Heights (radii) in front of the eye's centre, along the view, between which the turn fades to
nothing: lid skin above the eye lies near the centre's plane, and a hard cut there tore it."""


@dataclass
class FrontView:
    """An orthographic view of one eye from the head's front.

    Attributes:
        origins, directions: (N, 3) rays.
        forward, up, lateral: (3,) unit axes of the view (``up`` across the image's rows).
        faces: ids of the triangles near the eye, the only ones the rays are cast at.
        eye_face: (len(faces),) bool, which of those are the eye's.
    """

    origins: np.ndarray
    directions: np.ndarray
    forward: np.ndarray
    up: np.ndarray
    lateral: np.ndarray
    faces: np.ndarray
    eye_face: np.ndarray


@dataclass
class Opening:
    """Where the eye shows in a front view, by column (C,) of ``COLUMN`` radii: the column
    centres (lateral, radii), the angle about the eye's lateral axis between the highest and
    lowest eye point seen (0 where none is), and their heights (radii; NaN where none is)."""

    columns: np.ndarray
    angle: np.ndarray
    top: np.ndarray
    bottom: np.ndarray


def prior_config(eyes: Sequence[Eye]) -> PriorConfig:
    """The prior's settings for a head with these ``eyes``: blinks of wide eyes are lengthened
    (``prior.lids``) only where a blink that leaves its eye open cannot be rebuilt here (an eye
    without its own triangles, or one missing), since lengthened lids tore on the cartoon and
    made spikes, and the turn shuts them with the lid's stretch spread over its band."""
    return PriorConfig(close_lids=not (len(eyes) == 2 and all(len(e.vertices) for e in eyes)))


def shut_blinks(held: dict[str, tuple[np.ndarray, np.ndarray]],
                carried: dict[str, np.ndarray], eyes: Sequence[Eye], vertices: np.ndarray,
                faces: np.ndarray, still_ids: np.ndarray, up: np.ndarray, forward: np.ndarray
                ) -> dict[str, tuple[float, np.ndarray]]:
    """{blink: (share of its eye it leaves showing, (V, 3) rebuilt blink)} for the blinks that
    leave more than ``OPEN_LIMIT`` of their eye showing at full weight as ``held`` ({blink:
    ((V, 3) deltas, (3,) the eye's recess)}, ``rig.blinks``); each is rebuilt from its
    ``carried`` (V, 3) deltas (``rebuild_blink``). ``still_ids`` never move."""
    v = np.asarray(vertices, float)
    movable = np.ones(len(v), bool)
    movable[still_ids] = False
    out = {}
    for eye in eyes:
        name = "eyeBlink" + eye.suffix
        if name not in held or name not in carried or not len(eye.vertices):
            continue
        view = front_view(eye, v, faces, up, forward)
        seen = seen_eye(v, faces, view)
        if len(seen) < MIN_SEEN * len(view.origins):
            continue
        delta, shift = held[name]
        moved = v + delta
        moved[eye.vertices] += shift
        share = len(seen_eye(moved, faces, view)) / len(seen)
        if share > OPEN_LIMIT:
            out[name] = (share, rebuild_blink(carried[name], eye, v, faces, view, seen, movable))
    return out


def rebuild_blink(delta: np.ndarray, eye: Eye, vertices: np.ndarray, faces: np.ndarray,
                  view: FrontView, seen: np.ndarray, movable: np.ndarray) -> np.ndarray:
    """(V, 3) the blink ``delta`` with its upper lid turned down from neutral over the eye
    (``turn_upper_lid``) and blended into ``delta`` where the turn fades.

    While more than ``SHUT_SHARE`` of the ``seen`` (n, 3) neutral eye points still show, the
    turn is redone from neutral with the columns where they show (and, fading, their
    neighbours) scaled to the next of ``TURN_SCALES``. The eye usually still shows toward one
    corner only, and scaling every column brought the middle of the lid down past the lower lid.
    One turn from neutral keeps the lid's stretch smooth; turning the shut lid again by what
    still showed tore it."""
    v = vertices
    shape = opening(seen, eye, view)
    scale = np.full(len(shape.angle), TURN_SCALES[0])
    for step, nxt in zip(TURN_SCALES, TURN_SCALES[1:] + (None,)):
        turned, weight = turn_upper_lid(v, eye, view, replace(shape, angle=scale * shape.angle),
                                        movable)
        d = weight[:, None] * (turned - v) + (1.0 - weight[:, None]) * np.asarray(delta, float)
        still = seen_eye(v + d, faces, view)
        if nxt is None or len(still) <= SHUT_SHARE * len(seen):
            break
        scale = np.maximum(scale, step + (nxt - step) * _showing_columns(still, eye, view,
                                                                         shape.columns))
    return d.astype(np.float32)


def _showing_columns(points: np.ndarray, eye: Eye, view: FrontView, columns: np.ndarray
                     ) -> np.ndarray:
    """(C,) in [0, 1]: 1 in the columns where eye ``points`` (n, 3) still show, fading over
    about a column to each side (a hard step in the turn sheared the lid)."""
    from scipy.ndimage import gaussian_filter1d

    r = float(eye.radius)
    edges = np.r_[columns - 0.5 * COLUMN, columns[-1] + 0.5 * COLUMN]
    col = np.clip(np.digitize((points - eye.center) @ view.lateral / r, edges) - 1, 0,
                  len(columns) - 1)
    shows = np.zeros(len(columns))
    shows[col] = 1.0
    peak = gaussian_filter1d(np.eye(1, 9, 4)[0], 1.0, mode="constant")[4]  # one column's own
    return np.clip(gaussian_filter1d(shows, 1.0, mode="constant") / peak, 0.0, 1.0)


def front_view(eye: Eye, vertices: np.ndarray, faces: np.ndarray, up: np.ndarray,
               forward: np.ndarray) -> FrontView:
    """The ``FrontView`` of ``eye`` along the head's ``forward``, ``up`` (3,) each, cast at the
    triangles within 4 radii of the eye's centre."""
    c, r = np.asarray(eye.center, float), float(eye.radius)
    f = _unit(np.asarray(forward, float))
    u = _unit(np.asarray(up, float) - (np.asarray(up, float) @ f) * f)
    lat = np.cross(u, f)
    s = ((np.arange(VIEW_PX) + 0.5) / VIEW_PX * 2.0 - 1.0) * VIEW_SPAN * r
    gx, gy = (g.reshape(-1, 1) for g in np.meshgrid(s, s))
    origins = c + 8.0 * r * f + gx * lat + gy * u
    near = np.flatnonzero((np.linalg.norm(vertices[faces] - c, axis=2) < 4.0 * r).any(1))
    is_eye = np.zeros(len(vertices), bool)
    is_eye[eye.vertices] = True
    return FrontView(origins, np.broadcast_to(-f, origins.shape).copy(), f, u, lat, near,
                     is_eye[faces[near]].all(1))


def seen_eye(vertices: np.ndarray, faces: np.ndarray, view: FrontView) -> np.ndarray:
    """(n, 3) the points of the eye that ``view``'s rays hit first on the mesh ``vertices``."""
    from toporig_cli.landmarks.render import RayTarget

    face, _, points = RayTarget(vertices, faces[view.faces]).intersect(view.origins,
                                                                        view.directions)
    hit = face >= 0
    hit[hit] = view.eye_face[face[hit]]
    return points[hit]


def opening(points: np.ndarray, eye: Eye, view: FrontView) -> Opening:
    """The ``Opening`` of the eye points seen, ``points`` (n, 3)."""
    c, r = np.asarray(eye.center, float), float(eye.radius)
    axis, up, _ = _eye_axes(eye, view)
    rel = points - c
    edges = np.arange(-VIEW_SPAN, VIEW_SPAN + 1e-9, COLUMN)
    columns = 0.5 * (edges[1:] + edges[:-1])
    col = np.clip(np.digitize(rel @ view.lateral / r, edges) - 1, 0, len(columns) - 1)
    height = rel @ view.up / r
    elevation = np.arctan2(rel @ up, rel @ axis)
    lo_el, hi_el = _column_range(col, elevation, len(columns))
    bottom, top = _column_range(col, height, len(columns))
    from scipy.ndimage import gaussian_filter1d

    # the turn varies smoothly across the eye (a column's own angle, cut hard, sheared the lid)
    angle = gaussian_filter1d(np.nan_to_num(hi_el - lo_el), 1.0)
    return Opening(columns, angle, top, bottom)


def turn_upper_lid(positions: np.ndarray, eye: Eye, view: FrontView, shape: Opening,
                   movable: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """((V, 3) ``positions`` with the upper lid turned down about the eye's lateral axis by its
    column's ``shape.angle``, faded (``LID_BAND``, ``FADE``); (V,) the blend weight of the
    turned lid, the fade, less toward the columns that barely turn (the corners, which keep the
    learned blink))."""
    c, r = np.asarray(eye.center, float), float(eye.radius)
    lateral_axis = _eye_axes(eye, view)[2]
    rel = positions - c
    x, y = rel @ view.lateral / r, rel @ view.up / r
    known = np.isfinite(shape.top)
    if not known.any():
        return positions.copy(), np.zeros(len(positions))
    top = np.interp(x, shape.columns[known], shape.top[known])
    bottom = np.interp(x, shape.columns[known], shape.bottom[known])
    angle = np.interp(x, shape.columns, shape.angle)
    dist = np.linalg.norm(rel, axis=1) / r
    depth = rel @ view.forward / r
    half = np.maximum(0.5 * (top - bottom), CORNER)
    upper = movable & (y > 0.5 * (top + bottom) - half) & (depth > FRONT[1]) & (dist < FADE[1])
    fade = (np.clip(1.0 - (y - top) / LID_BAND, 0.0, 1.0)
            * _cosine_fade((0.5 * (top + bottom) + half - y) / (2.0 * half))
            * _cosine_fade((dist - FADE[0]) / (FADE[1] - FADE[0]))
            * _cosine_fade((FRONT[0] - depth) / (FRONT[0] - FRONT[1])))
    fade = np.where(upper, fade, 0.0)
    turn = (angle * fade)[:, None]
    k = lateral_axis
    turned = (rel * np.cos(turn) + np.cross(k, rel) * np.sin(turn)
              + np.outer(rel @ k, k) * (1.0 - np.cos(turn)))
    weight = fade * np.clip(angle / (0.5 * shape.angle.max() + 1e-12), 0.0, 1.0)
    return c + turned, weight


def _eye_axes(eye: Eye, view: FrontView) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The eye's (axis, up, lateral) unit vectors: its gaze, the view's up square to it, and
    the axis a turn by a positive angle about which takes the up vector toward the front and
    then down."""
    axis = np.asarray(eye.iris_center, float) - np.asarray(eye.center, float)
    axis = _unit(axis) if np.linalg.norm(axis) > 1e-9 * eye.radius else view.forward
    up = _unit(view.up - (view.up @ axis) * axis)
    return axis, up, np.cross(up, axis)


def _column_range(col: np.ndarray, values: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Per column (n,), the least and greatest of ``values`` (NaN for an empty column)."""
    lo, hi = np.full(n, np.inf), np.full(n, -np.inf)
    np.minimum.at(lo, col, values)
    np.maximum.at(hi, col, values)
    empty = ~np.isfinite(lo)
    lo[empty], hi[empty] = np.nan, np.nan
    return lo, hi


def _cosine_fade(t: np.ndarray) -> np.ndarray:
    """1 for t <= 0, easing to 0 at t >= 1."""
    return 0.5 * (1.0 + np.cos(np.pi * np.clip(t, 0.0, 1.0)))


def _unit(x: np.ndarray) -> np.ndarray:
    return x / np.linalg.norm(x)
