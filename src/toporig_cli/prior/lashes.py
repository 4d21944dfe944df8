"""Eyelash cards in the prior: the template's follow the registered lids, and a head's own cards,
separate or welded to the lid margins, take the template's lash motion.

ICT's lashes swing with the lids: a blink carries their tips down past the lower lid, further
than the lid margin moves. A head's card that draws from the skin behind it stays up and pokes
through the closed lid.

A separate card is a component of its own, and ``prior.transfer.component_groups`` gives it the
template's lash group. A card welded to the lid margin is one component with the skin;
``match_welded_cards`` finds it:

1. ``seeds``: skin vertices within ``LASH_NEAR`` of a template card of their lid side, and
   nearer than ``LASH_SHARE`` x their skin match;
2. ``cards``: the connected pieces of the head that stand off the template's registered skin
   (farther than ``LASH_OFF``, and nearer a template card than the skin: a card's root on the
   lid margin does not, nor does lid skin beside it) and hold a seed;
3. ``thin``: a piece counts when at least ``LASH_THIN`` of its vertices lie on or next to an
   open edge, as on a strip (a patch of skin that a loose registration left off the template
   has no open edges);

and every vertex of a card takes the nearest lash point of its lid side.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from toporig_cli.prior.fit import boundary_edges
from toporig_cli.prior.surface import closest_on_surface
from toporig_cli.prior.template import LASHES

LASH_NEAR = 0.3
LASH_SHARE = 0.5
LASH_OFF = 0.1
LASH_THIN = 0.35
LASH_REACH = 1.0
"""Template centimetres and shares of ``match_welded_cards`` (module docstring); a head vertex
farther than ``LASH_REACH`` from every template card vertex is never part of a card."""


def follow_lids(before: np.ndarray, after: np.ndarray, group: np.ndarray,
                k: int = 4) -> np.ndarray:
    """``after`` (N, 3), the registered template, with its lash cards moved as the registration
    moved the skin they are rooted in: each lash vertex by the mean displacement of its ``k``
    nearest skin vertices in ``before`` (N, 3), so the cards stay on the lid margins."""
    lash = np.flatnonzero(group == LASHES)
    if len(lash) == 0:
        return after
    skin = np.flatnonzero(group == 0)
    _, j = cKDTree(before[skin]).query(before[lash], k=k)
    out = after.copy()
    out[lash] = before[lash] + (after[skin[j]] - before[skin[j]]).mean(1)
    return out


def match_welded_cards(head_v: np.ndarray, head_f: np.ndarray, skin: np.ndarray,
                       head_lab: np.ndarray, template_v: np.ndarray, template_f: np.ndarray,
                       template_group: np.ndarray, tri_lab: np.ndarray, face: np.ndarray,
                       bary: np.ndarray, dist: np.ndarray, candidates: int = 16) -> np.ndarray:
    """Re-match, in place, the head's welded lash cards onto the template's lashes.

    Args:
        head_v, head_f: the head in the template's frame; skin: (V,) bool its skin vertices;
            head_lab: (V,) seam labels.
        template_v, template_f, template_group: the fitted template; tri_lab: (T,) the seam
            label of each template triangle.
        face, bary, dist: (V,) / (V, 3) / (V,) every head vertex's match (its skin match on
            the skin), updated for the card vertices.
    Returns:
        (V,) bool: the card vertices.
    """
    lash_tri = template_group[template_f[:, 0]] == LASHES
    cards = np.zeros(len(head_v), bool)
    if not lash_tri.any() or not skin.any():
        return cards
    lash_f, lash_b, lash_d = _nearest_lash(head_v, skin, head_lab, template_v, template_f,
                                           lash_tri, tri_lab, candidates)
    seeds = skin & (lash_d < LASH_NEAR) & (lash_d < LASH_SHARE * dist)
    if not seeds.any():
        return cards
    off = skin & (dist > LASH_OFF) & (lash_d < dist)
    edges = np.concatenate([head_f[:, [0, 1]], head_f[:, [1, 2]], head_f[:, [2, 0]]])
    e = edges[off[edges].all(1)]
    n = len(head_v)
    graph = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    _, piece = connected_components(graph, directed=False)
    rim = np.zeros(n, bool)
    rim[boundary_edges(head_f).ravel()] = True
    rim[edges[rim[edges[:, 0]], 1]] = True  # and their neighbours
    count = np.bincount(piece[off], minlength=n)
    thin = np.bincount(piece[off], weights=rim[off], minlength=n) >= LASH_THIN * count
    held = np.bincount(piece[seeds & off], minlength=n) > 0
    cards = off & (held & thin)[piece]
    face[cards], bary[cards], dist[cards] = lash_f[cards], lash_b[cards], lash_d[cards]
    return cards


def _nearest_lash(head_v: np.ndarray, skin: np.ndarray, head_lab: np.ndarray,
                  template_v: np.ndarray, template_f: np.ndarray, lash_tri: np.ndarray,
                  tri_lab: np.ndarray, candidates: int
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each skin vertex's nearest template lash point of a compatible lid side, within
    ``LASH_REACH`` of a card vertex: face (V,), bary (V, 3), distance (V,) (inf elsewhere)."""
    face = np.zeros(len(head_v), np.int64)
    bary = np.zeros((len(head_v), 3))
    dist = np.full(len(head_v), np.inf)
    cards = np.unique(template_f[lash_tri])
    near, _ = cKDTree(template_v[cards]).query(head_v, distance_upper_bound=LASH_REACH)
    near = skin & np.isfinite(near)
    for lab in np.unique(head_lab[near]).tolist():
        sel = np.flatnonzero(near & (head_lab == lab))
        allowed = lash_tri & ((tri_lab == lab) | (tri_lab == 0)) if lab else lash_tri
        if allowed.any():
            face[sel], bary[sel], dist[sel], _ = closest_on_surface(
                template_v, template_f, head_v[sel], None, allowed, candidates)
    return face, bary, dist
