"""Non-rigid refinement of the warped template onto the head's surface (the prior's step 2b).

The landmark TPS warp places the template within a few millimetres of the head, but between
landmarks it slides tangentially, and the expression deltas change fast across lips and lids.
This stage pulls every template skin vertex toward its closest compatible point on the head
(same lip/lid side, normals that agree), with a membrane term that keeps the warped
template's edge vectors and a weak tether to the warped start; the stiffness drops over a few
rounds (non-rigid ICP, Amberg et al. 2007, in its simplest linear form). Far-off matches
(a mask cut at the ears, a missing back of the head) are dropped each round.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toporig_cli.core.geometry import unique_edges, vertex_normals
from toporig_cli.core.threads import each
from toporig_cli.prior.surface import TriangleIndex


@dataclass(frozen=True)
class RegisterConfig:
    """Settings of ``register_template`` (chosen on a built val split).

    Attributes:
        stiffness: membrane weight per round (relative to the data term), stiff to loose.
        tether: weight pulling every vertex to its warped start (keeps parts without data).
        reject: data points farther than this x the median distance of a round are dropped.
        normal_min: cos of the largest normal disagreement for a data point.
        candidates: head triangles tried per template vertex.
    """

    stiffness: tuple[float, ...] = (20.0, 5.0, 2.0, 0.5)
    tether: float = 0.05
    reject: float = 3.0
    normal_min: float = 0.5
    candidates: int = 8


def register_template(warped: np.ndarray, t_faces: np.ndarray, movable: np.ndarray,
                      t_label: np.ndarray, head_v: np.ndarray, head_f: np.ndarray,
                      head_allowed: np.ndarray, head_label: np.ndarray,
                      config: RegisterConfig = RegisterConfig()) -> np.ndarray:
    """The warped template (N, 3) moved onto the head's surface.

    Args:
        warped: (N, 3) template after the TPS warp, in the head's aligned frame.
        t_faces: (T, 3) template triangles; movable: (N,) bool vertices that take data
            (the skin); t_label: (N,) seam labels of the template (0 outside the bands).
        head_v, head_f: the head in the same frame; head_allowed: (F,) bool faces to match
            (its skin); head_label: (V,) the head's seam labels.
    Returns:
        (N, 3) float64 registered positions.
    """
    import scipy.sparse as sp

    e = unique_edges(t_faces)
    solved = _with_movable(len(warped), e, movable)
    if not solved.any():
        return np.array(warped, np.float64)
    e = e[solved[e[:, 0]]]
    local = np.cumsum(solved) - 1
    n = int(solved.sum())
    inc = sp.coo_matrix((np.r_[np.ones(len(e)), -np.ones(len(e))],
                         (np.r_[np.arange(len(e)), np.arange(len(e))],
                          np.r_[local[e[:, 0]], local[e[:, 1]]])), shape=(len(e), n)).tocsr()
    lap = (inc.T @ inc).tocsc()
    start = warped[solved]
    rest = lap @ start
    movable, t_label = movable[solved], t_label[solved]
    f_lab3 = head_label[head_f]
    f_lab = np.where((f_lab3 == f_lab3[:, :1]).all(1), f_lab3[:, 0], 0)
    labels = [lab for lab in np.unique(t_label[movable]).tolist()
              if (head_allowed & ((f_lab == lab) | (f_lab == 0) | (lab == 0))).any()]

    def index(lab: int) -> TriangleIndex:
        return TriangleIndex(head_v, head_f, head_allowed & ((f_lab == lab) | (f_lab == 0))
                             if lab else head_allowed)

    indexes = dict(zip(labels, each(index, labels)))
    x = start.copy()
    sub_faces = local[t_faces[solved[t_faces[:, 0]]]]
    solve = _SPDSolver()
    for alpha in config.stiffness:
        normals = vertex_normals(x, sub_faces)
        target = np.zeros_like(x)
        weight = np.zeros(n)
        for lab, index in indexes.items():
            sel = np.flatnonzero(movable & (t_label == lab))
            f, b, d, ok = index.closest(x[sel], normals[sel], config.candidates,
                                        config.normal_min)
            target[sel] = np.einsum("mj,mjc->mc", b, head_v[head_f[f]])
            weight[sel] = ok
        dist = np.linalg.norm(target - x, axis=1)
        live = weight > 0
        if not live.any():
            break
        weight[dist > config.reject * np.median(dist[live])] = 0.0
        a = alpha * lap + sp.diags(weight + config.tether)
        rhs = alpha * rest + weight[:, None] * target + config.tether * start
        x = solve(a.tocsc(), rhs)
    out = warped.copy()
    out[solved] = x
    return out


def _with_movable(n: int, edges: np.ndarray, movable: np.ndarray) -> np.ndarray:
    """(n,) bool: the vertices of connected components with a movable vertex. The others take
    no data, so the membrane and the tether keep them exactly at their warped start."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    graph = sp.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    _, comp = connected_components(graph, directed=False)
    return np.isin(comp, np.unique(comp[movable]))


class _SPDSolver:
    """Solutions of a sequence of symmetric positive definite sparse systems with one sparsity
    pattern (the registration's rounds: the membrane plus a diagonal): qdldl's LDL^T, its
    AMD ordering and symbolic factorization done on the first and only the numbers refactored
    after. Half of SuperLU's time on a 24k-vertex template, the same solutions to 1e-12."""

    def __init__(self) -> None:
        self._ldl = None

    def __call__(self, a, rhs: np.ndarray) -> np.ndarray:
        """(n, c) solution of ``a`` (n, n) x = ``rhs`` (n, c)."""
        import qdldl

        if self._ldl is None:
            self._ldl = qdldl.Solver(a)
        else:
            self._ldl.update(a)
        return np.stack([self._ldl.solve(np.ascontiguousarray(col)) for col in rhs.T], 1)
