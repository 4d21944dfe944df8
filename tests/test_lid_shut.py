"""``rig.lid_shut``: a blink that leaves its eye open is rebuilt so that it shuts, and a blink
that shuts is left alone."""

import numpy as np

from toporig_cli.rig.eyes import Eye
from toporig_cli.rig.lid_shut import MIN_SEEN, OPEN_LIMIT, front_view, seen_eye, shut_blinks


def _open_eye(tall: float = 15.0, wide: float = 45.0) -> tuple[np.ndarray, np.ndarray, Eye]:
    """A unit eye behind a lid shell at 1.05 radii with an opening +-``tall`` deg high and
    +-``wide`` deg across; the upper and lower lids meet beyond it, as at the corners of a real
    eye."""
    import trimesh

    ball = trimesh.creation.icosphere(4)
    el, az = np.meshgrid(np.radians(np.linspace(-85, 85, 35)), np.radians(np.linspace(-85, 85, 35)),
                         indexing="ij")
    shell = 1.05 * np.stack([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)],
                            -1).reshape(-1, 3)
    grid = np.arange(el.size).reshape(el.shape)
    quads = np.stack([grid[:-1, :-1], grid[1:, :-1], grid[1:, 1:], grid[:-1, 1:]], -1).reshape(-1, 4)
    centre_el = np.degrees(0.5 * (el[:-1, :-1] + el[1:, 1:])).reshape(-1)
    centre_az = np.degrees(0.5 * (az[:-1, :-1] + az[1:, 1:])).reshape(-1)
    keep = ~((np.abs(centre_el) < tall) & (np.abs(centre_az) < wide))
    quads = quads[keep]
    n = len(ball.vertices)
    v = np.r_[ball.vertices, shell]
    faces = np.r_[ball.faces, np.r_[quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]] + n]
    return v, faces, Eye("left", np.arange(n), (0,), np.zeros(3), 1.0, np.array([0, 0, 1.0]))


def test_open_blink_is_rebuilt_to_shut_and_a_shut_one_is_kept():
    v, faces, eye = _open_eye()
    up, forward = np.array([0, 1.0, 0]), np.array([0, 0, 1.0])
    view = front_view(eye, v, faces, up, forward)
    neutral = len(seen_eye(v, faces, view))
    still = np.zeros((len(v), 3))  # a blink that does not move the lid
    got = shut_blinks({"eyeBlink_L": (still, np.zeros(3))}, {"eyeBlink_L": still}, [eye], v,
                      faces, eye.vertices, up, forward)
    share, blink = got["eyeBlink_L"]
    shut = len(seen_eye(v + blink, faces, view))
    print("neutral", neutral, "shut", shut, "left open before", share)
    assert neutral > 1000 and share > 0.99
    assert shut <= 0.01 * neutral
    moved = np.linalg.norm(blink, axis=1) > 1e-6
    assert not moved[eye.vertices].any() and moved.sum() > 50
    assert np.linalg.norm(v + blink, axis=1)[len(eye.vertices):].min() > 1.0
    # the upper lid comes down; the lower lid stays
    assert (blink[(v[:, 1] > 0.3) & moved, 1] < 0).all()
    assert not moved[v[:, 1] < -0.3].any()

    assert shut_blinks({"eyeBlink_L": (blink, np.zeros(3))}, {"eyeBlink_L": still}, [eye], v,
                       faces, eye.vertices, up, forward) == {}
    assert OPEN_LIMIT < 0.1


def test_hold_eyes_rebuilds_an_open_blink_and_draws_the_eye_back():
    """As the rig holds it: rebuilt, then held again, the eye drawn back and no lid in it."""
    from toporig_cli.rig.blinks import hold_eyes

    v, faces, eye = _open_eye()
    frame = (np.array([0, 1.0, 0]), np.array([0, 0, 1.0]))
    learned = np.zeros((1, len(v), 3), np.float32)
    held = hold_eyes(learned, ("eyeBlink_L",), [eye], v, faces, frame=frame)
    assert held.rebuilt["eyeBlink_L"] > 0.99
    shift = held.recess.get("eyeBlink_L", (0, np.zeros(3)))[1]
    moved = v + learned[0]
    moved[eye.vertices] += shift
    view = front_view(eye, v, faces, *frame)
    assert len(seen_eye(moved, faces, view)) <= 0.01 * len(seen_eye(v, faces, view))
    n = len(eye.vertices)
    assert np.linalg.norm(moved[n:] - shift, axis=1).min() > 0.99
    untouched = np.zeros((1, len(v), 3), np.float32)
    assert hold_eyes(untouched, ("eyeBlink_L",), [eye], v, faces).rebuilt == {}


def test_an_eye_the_front_view_barely_sees_is_left_alone():
    """A slit of an opening (a hidden layer taken for the eye looks like this): too few rays
    see the eye for its open share to mean anything, so the blink is not rebuilt."""
    v, faces, eye = _open_eye(tall=3.0, wide=3.0)
    up, forward = np.array([0, 1.0, 0]), np.array([0, 0, 1.0])
    view = front_view(eye, v, faces, up, forward)
    assert 0 < len(seen_eye(v, faces, view)) < MIN_SEEN * len(view.origins)
    still = np.zeros((len(v), 3))
    assert shut_blinks({"eyeBlink_L": (still, np.zeros(3))}, {"eyeBlink_L": still}, [eye], v,
                       faces, eye.vertices, up, forward) == {}


def test_only_the_columns_where_the_eye_still_shows_turn_further():
    """``rebuild_blink`` scales up the turn where the eye still shows (and fades it over about
    a column to each side), not across the lid: scaled everywhere, the middle of the example
    head's lid came down past its lower lid to shut one corner."""
    from toporig_cli.rig.lid_shut import COLUMN, _showing_columns

    v, faces, eye = _open_eye()
    view = front_view(eye, v, faces, np.array([0, 1.0, 0]), np.array([0, 0, 1.0]))
    columns = np.arange(-1.35, 1.36, COLUMN)
    at = 3  # a corner column
    w = _showing_columns(np.array([[columns[at], 0.0, 0.3]]), eye, view, columns)
    assert w[at] == 1.0
    assert 0.0 < w[at + 1] < 1.0 and 0.0 < w[at - 1] < 1.0
    assert (w[at + 4:] < 1e-3).all()
    assert _showing_columns(np.zeros((0, 3)), eye, view, columns).max() == 0.0
