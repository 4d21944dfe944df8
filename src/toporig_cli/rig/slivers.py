"""Vertices joined by a sliver edge move together (``tie_slivers``).

Scans, remeshes and boolean-cut sculpts carry edges far shorter than their neighbours (0.03 mm
on a 3 mm mesh). Two such vertices take their motion from nearby but different points of the
template, so a 0.03 mm edge grows to 0.15 mm: invisible, but a tear by ``eval``'s test (an
edge stretched past 3x), and a sliver face that may flip. Of the 14 blinks of the two examples
and the 16 generated heads that tore, 7 tore only at such edges
(``benchmarks/results/check_slivers``). Each connected group of sliver edges takes its mean
motion: its edges keep their length, and what is not a sliver moves as before.

Dimension letters: K targets, V welded vertices, n tied vertices, G groups.
"""

from __future__ import annotations

import numpy as np

from toporig_cli.core.geometry import unique_edges

SLIVER = 0.1
"""An edge shorter than this fraction of the mesh's median edge is a sliver."""
MAX_SPAN = 0.5
"""A group of slivers reaching further than this fraction of the median edge from its centre
is left alone (a fan of slivers spanning a real surface)."""


def sliver_groups(vertices: np.ndarray, faces: np.ndarray, skip: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(n,) the vertices to tie and (n,) their group, for the sliver edges of ``faces`` (F, 3)
    on ``vertices`` (V, 3) whose ends are not in ``skip`` (rigid parts: eyes, teeth)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    edges = unique_edges(f)
    length = np.linalg.norm(v[edges[:, 0]] - v[edges[:, 1]], axis=1)
    median = float(np.median(length)) if len(length) else 0.0
    short = edges[length < SLIVER * median]
    if skip is not None and len(skip) and len(short):
        free = np.ones(len(v), bool)
        free[np.asarray(skip, np.int64)] = False
        short = short[free[short].all(1)]
    if not len(short):
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    ids = np.unique(short)
    local = np.searchsorted(ids, short)
    graph = coo_matrix((np.ones(len(short)), (local[:, 0], local[:, 1])),
                       shape=(len(ids), len(ids)))
    _, group = connected_components(graph, directed=False)
    size = np.bincount(group)
    centre = np.stack([np.bincount(group, v[ids, c]) for c in range(3)], 1) / size[:, None]
    span = np.zeros(len(size))
    np.maximum.at(span, group, np.linalg.norm(v[ids] - centre[group], axis=1))
    keep = (span <= MAX_SPAN * median)[group]
    ids, group = ids[keep], group[keep]
    return ids, np.unique(group, return_inverse=True)[1]


def tie_slivers(deltas: np.ndarray, groups: tuple[np.ndarray, np.ndarray]) -> None:
    """Give, in place, every group of ``groups`` (``sliver_groups``) its mean motion in each of
    ``deltas`` (K, V, 3)."""
    ids, group = groups
    if not len(ids):
        return
    from scipy.sparse import csr_matrix

    size = np.bincount(group)
    mean = csr_matrix((1.0 / size[group], (group, np.arange(len(ids)))),
                      shape=(len(size), len(ids)))
    k = deltas.shape[0]
    tied = deltas[:, ids].transpose(1, 0, 2).reshape(len(ids), k * 3).astype(np.float64)
    deltas[:, ids] = (mean @ tied)[group].reshape(len(ids), k, 3).transpose(1, 0, 2)
