"""Lash cards in the prior (``prior.lashes``): welded cards found and matched, skin left alone."""

from __future__ import annotations

import numpy as np

from toporig_cli.prior.lashes import LASH_OFF, follow_lids, match_welded_cards
from toporig_cli.prior.surface import closest_on_surface
from toporig_cli.prior.template import LASHES


def grid(nx: int, ny: int, x0: float, x1: float, y0: float, y1: float,
         z: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A flat (nx x ny)-vertex sheet in the plane z, two triangles per cell."""
    xs, ys = np.meshgrid(np.linspace(x0, x1, nx), np.linspace(y0, y1, ny), indexing="ij")
    v = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)], 1)
    i = np.arange(nx * ny).reshape(nx, ny)
    a, b, c, d = i[:-1, :-1].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel(), i[:-1, 1:].ravel()
    return v, np.r_[np.c_[a, b, c], np.c_[a, c, d]]


def card(nx: int, x0: float, x1: float, heights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A strip standing up from the line y = 0, z = 0 (its first row is its root)."""
    v, f = grid(nx, len(heights), x0, x1, 0.0, 1.0)
    v[:, 2] = np.tile(heights, nx)
    v[:, 1] = 0.0
    return v, f


def skin_match(head_v, skin_v, skin_f):
    face, bary, dist, _ = closest_on_surface(skin_v, skin_f, head_v)
    return face, bary, dist


def test_a_welded_card_is_matched_and_the_skin_is_not() -> None:
    """A skin sheet with a strip welded along a line (sharing its root vertices) against a
    template with the same skin and a lash card in the same place: the strip above the root
    takes lash points, the sheet keeps its skin match."""
    skin_v, skin_f = grid(21, 21, -2.0, 2.0, -2.0, 2.0)
    heights = np.linspace(0.0, 0.6, 7)
    cv, cf = card(11, -1.0, 1.0, heights)
    root = np.flatnonzero(cv[:, 2] == 0.0)
    on_skin = np.argmin(np.linalg.norm(cv[root, None] - skin_v[None], axis=2), axis=1)
    remap = np.arange(len(cv)) + len(skin_v)
    remap[root] = on_skin  # welded: the card's root row is the sheet's vertices
    head_v = np.r_[skin_v, cv]
    head_f = np.r_[skin_f, remap[cf]]
    tmpl_v = np.r_[skin_v, cv + [0.0, 0.0, 0.02]]
    tmpl_f = np.r_[skin_f, cf + len(skin_v)]
    tmpl_group = np.r_[np.zeros(len(skin_v), np.int64), np.full(len(cv), LASHES)]
    face, bary, dist = skin_match(head_v, skin_v, skin_f)
    before = face.copy()
    cards = match_welded_cards(head_v, head_f, np.ones(len(head_v), bool),
                               np.zeros(len(head_v), np.int64), tmpl_v, tmpl_f, tmpl_group,
                               np.zeros(len(tmpl_f), np.int64), face, bary, dist)
    strip = np.zeros(len(head_v), bool)
    strip[len(skin_v):] = cv[:, 2] > LASH_OFF
    assert cards[strip].all()
    assert not cards[:len(skin_v)].any()
    assert (tmpl_group[tmpl_f[face[strip], 0]] == LASHES).all()
    np.testing.assert_array_equal(face[:len(skin_v)], before[:len(skin_v)])


def test_skin_off_the_template_near_a_card_stays_skin() -> None:
    """A patch of the head's sheet raised off the template's skin, right under the template's
    lash card (a loose registration; the head has no lashes): not thin, so not a card."""
    skin_v, skin_f = grid(21, 21, -2.0, 2.0, -2.0, 2.0)
    head_v = skin_v.copy()
    patch = (np.abs(head_v[:, 0]) < 1.0) & (np.abs(head_v[:, 1]) < 0.6)
    head_v[patch, 2] = 0.25
    cv, cf = card(11, -1.0, 1.0, np.linspace(0.0, 0.6, 7))
    cv[:, 2] = 0.3  # lying flat just above the raised patch
    cv[:, 1] = np.repeat(np.linspace(-0.5, 0.5, 7)[None], 11, 0).ravel()
    tmpl_v = np.r_[skin_v, cv]
    tmpl_f = np.r_[skin_f, cf + len(skin_v)]
    tmpl_group = np.r_[np.zeros(len(skin_v), np.int64), np.full(len(cv), LASHES)]
    face, bary, dist = skin_match(head_v, skin_v, skin_f)
    cards = match_welded_cards(head_v, skin_f, np.ones(len(head_v), bool),
                               np.zeros(len(head_v), np.int64), tmpl_v, tmpl_f, tmpl_group,
                               np.zeros(len(tmpl_f), np.int64), face, bary, dist)
    assert not cards.any()


def test_template_lashes_follow_the_registered_lid() -> None:
    """The registration moved the skin 1 mm up: the lash card moves with it; the skin keeps
    the registration's positions."""
    skin_v, _ = grid(5, 5, -1.0, 1.0, -1.0, 1.0)
    cv, _ = card(5, -0.5, 0.5, np.linspace(0.0, 0.4, 3))
    before = np.r_[skin_v, cv]
    group = np.r_[np.zeros(len(skin_v), np.int64), np.full(len(cv), LASHES)]
    after = before.copy()
    after[:len(skin_v), 1] += 0.1
    out = follow_lids(before, after, group)
    np.testing.assert_allclose(out[len(skin_v):], cv + [0.0, 0.1, 0.0])
    np.testing.assert_array_equal(out[:len(skin_v)], after[:len(skin_v)])


def test_moved_landmarks_stay_off_the_lash_cards() -> None:
    """``prior.refine.landmark_surface``: a landmark the fit puts on a lash card is dropped onto
    the skin behind it; without lash cards every face is allowed."""
    from toporig_cli.prior.refine import landmark_surface
    from toporig_cli.prior.surface import closest_on_surface

    skin_v, skin_f = grid(5, 5, -1.0, 1.0, -1.0, 1.0)
    cv, cf = card(5, -0.5, 0.5, np.linspace(0.1, 0.5, 3))
    v = np.r_[skin_v, cv]
    f = np.r_[skin_f, cf + len(skin_v)]
    group = np.r_[np.zeros(len(skin_v), np.int64), np.full(len(cv), LASHES)]
    allowed = landmark_surface(f, group)
    face, _, _, _ = closest_on_surface(v, f, np.array([[0.0, 0.0, 0.3]]), allowed=allowed)
    assert face[0] < len(skin_f)
    assert closest_on_surface(v, f, np.array([[0.0, 0.0, 0.3]]))[0][0] >= len(skin_f)
    assert landmark_surface(f, np.zeros(len(v), np.int64)) is None
