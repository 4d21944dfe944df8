"""``rig.mouth_fit.fit_mouth``'s search: whatever order it tries the views in, it keeps the
candidate the plain rule picks (the first hidden at neutral and at every jaw pose; else, of those
hidden at neutral, the one showing the fewest points at the poses; else none)."""

from __future__ import annotations

import numpy as np
import pytest

from toporig_cli.rig import mouth_fit
from toporig_cli.rig.targets import ExtraPrimitive

TETRA = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
TRIS = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


def _candidates() -> list[tuple[float, float]]:
    return sorted(((b, s) for b in mouth_fit.SETBACKS for s in mouth_fit.NARROWING),
                  key=lambda c: (c[0] / mouth_fit.SETBACKS[-1]
                                 + (1 - c[1]) / (1 - mouth_fit.NARROWING[-1]), c[0]))


def _plain_rule(shows: np.ndarray) -> int | None:
    """The candidate index the module docstring's rule picks from ``shows`` (C, 1 + P) counts."""
    for c, row in enumerate(shows):
        if not row.any():
            return c
    hidden = [c for c in range(len(shows)) if shows[c, 0] == 0]
    return min(hidden, key=lambda c: (shows[c, 1:].sum(), c)) if hidden else None


def _search(monkeypatch: pytest.MonkeyPatch, shows: np.ndarray) -> None:
    """Run ``fit_mouth`` with ``shows`` (C, 1 + P) as the exposure counts, check its pick."""
    cands = _candidates()
    poses = [mouth_fit.JawPose(skin=object(), rotation=np.eye(3), translation=np.zeros(3))
             for _ in range(shows.shape[1] - 1)]
    views = [None, *poses]
    origin, forward, width = np.zeros(3), np.array([0.0, 0, 1]), 2.0
    pivot = origin - mouth_fit.ARCH_CENTER_BEHIND * width * forward
    keys = {tuple(np.round(pivot + s * (TETRA[0] - pivot) - b * width * forward, 9)): c
            for c, (b, s) in enumerate(cands)}
    calls = []

    def counted(parts, skin, pose, first=False):
        c = keys[tuple(np.round(parts[0].positions[0], 9))]
        calls.append(c)
        return int(shows[c, next(i for i, v in enumerate(views) if v is pose)])

    monkeypatch.setattr(mouth_fit, "_exposed_count", counted)
    part = ExtraPrimitive(name="teeth_upper", positions=TETRA, triangles=TRIS, role="teeth_upper")
    fit = mouth_fit.fit_mouth([part], object(), poses, origin, forward, width)
    want = _plain_rule(shows)
    if want is None:
        assert fit.parts == []
    else:
        assert (fit.setback, fit.scale) == cands[want]
    assert len(calls) <= shows.size + len(cands)


@pytest.mark.parametrize("seed", range(12))
def test_search_picks_what_the_plain_rule_picks(monkeypatch: pytest.MonkeyPatch, seed: int):
    rng = np.random.default_rng(seed)
    views = 1 + int(rng.integers(0, 4))
    # exposure falls with the candidate's cost, at a random rate per view: some searches end
    # early, some fall back to the least shown
    cost = np.linspace(0.0, 1.0, len(_candidates()))[:, None]
    shows = (rng.random((len(cost), views)) * rng.uniform(0.5, 3.0, views)
             > cost + rng.uniform(-0.3, 0.9)).astype(int) * rng.integers(1, 50, (len(cost), 1))
    _search(monkeypatch, shows)


def test_search_finds_nothing_when_every_candidate_shows_at_neutral(
        monkeypatch: pytest.MonkeyPatch):
    shows = np.ones((len(_candidates()), 3), int)
    shows[::2, 1:] = 0
    _search(monkeypatch, shows)
