"""Facial performance captures -> per-frame ICT control weights (+ head and eye rotations).

Dimension letters: T frames, K = 53 ICT controls (``controls.ICT_NAMES`` order).

Formats (chosen by content, not suffix):

- **Live Link Face CSV** (Epic's iPhone app): header ``Timecode,BlendShapeCount,`` then the 52
  ARKit shapes in UpperCamel (``EyeBlinkLeft``, ..., ``TongueOut``), then optionally
  ``HeadYaw,HeadPitch,HeadRoll,LeftEyeYaw,LeftEyePitch,LeftEyeRoll,RightEyeYaw,...``.
  ``Timecode`` is ``HH:MM:SS:FF.sss`` (frame FF plus a sub-frame fraction at the timecode rate;
  the rate is inferred from the largest FF seen, 24/25/30/50/60, unless ``timecode_fps`` is
  given) or plain seconds. Times are shifted so the first frame is at 0 s. Rotations are read as
  radians (our reading of the app's export; not checked against an Apple/Epic reference).
- **Weights CSV**: header ``time`` (seconds) or ``frame`` (then ``fps`` is needed), then one
  column per control, ICT (``jawOpen``, ``eyeBlink_L``) or ARKit (``eyeBlinkLeft``) names in any
  case; optional ``HeadYaw``/... columns as above.
- **Weights JSON**: ``{"times": [T], "weights": {name: [T]}}`` or
  ``{"fps": F, "frames": [{"time": t (optional), name: w, ...}, ...]}``, optional ``"head"``:
  (T, 3) yaw/pitch/roll radians.

Name mapping ARKit -> ICT: ``browInnerUp`` and ``cheekPuff`` drive both ICT halves (``_L``/``_R``,
``controls.arkit_sources``); ``tongueOut`` has no ICT control and is ignored. Unknown column
names are refused (a typo would otherwise animate nothing).

Rotation convention (head and eyes), in the head frame of a Y-up, +Z-forward asset (glTF,
ICT): yaw about +Y (positive turns the face toward the subject's left, +X), pitch about +X
(positive tips the face down), roll about +Z; R = Ry(yaw) Rx(pitch) Rz(roll).
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from toporig_cli.controls import ARKIT_NAMES, ICT_NAMES, arkit_sources, to_ict_name
from toporig_cli.errors import InputError
from toporig_cli.io import read_file_limited

log = logging.getLogger(__name__)

MAX_CAPTURE_BYTES = 512 * 1024 * 1024
HEAD_COLUMNS = ("headyaw", "headpitch", "headroll")
EYE_COLUMNS = (("lefteyeyaw", "lefteyepitch", "lefteyeroll"),
               ("righteyeyaw", "righteyepitch", "righteyeroll"))
TIMECODE_RATES = (24, 25, 30, 50, 60)
_ICT_INDEX = {n: i for i, n in enumerate(ICT_NAMES)}
_ARKIT_LOWER = {a.lower(): a for a in ARKIT_NAMES}


@dataclass
class Capture:
    """A capture resampled to nothing yet: what the file holds, in ICT order.

    Attributes:
        times: (T,) float64 seconds, strictly increasing, ``times[0] >= 0``.
        weights: (T, K) float64 weights of the 53 ICT controls (zero for controls not captured).
        given: (K,) bool, controls the capture drives.
        head: (T, 3) float64 yaw/pitch/roll radians, or None.
        eyes: (T, 2, 3) float64 yaw/pitch/roll radians of the left (subject's) and right eye,
            or None.
        source: the file.
    """

    times: np.ndarray
    weights: np.ndarray
    given: np.ndarray
    head: np.ndarray | None = None
    eyes: np.ndarray | None = None
    source: str = ""
    ignored: list[str] = field(default_factory=list)

    @property
    def num_frames(self) -> int:
        return len(self.times)


def ict_sources(name: str) -> tuple[str, ...] | None:
    """ICT controls one capture column drives: ``()`` for ``tongueOut``, None if unknown."""
    key = name.strip()
    arkit = _ARKIT_LOWER.get(key.replace(" ", "").lower())
    if arkit is not None:
        return arkit_sources(arkit)
    ict = to_ict_name(key)
    return (ict,) if ict is not None else None


def read_capture(path: str | os.PathLike, timecode_fps: float | None = None,
                 fps: float | None = None) -> Capture:
    """Read any supported capture file (see the module docstring).

    Args:
        path: .csv or .json file.
        timecode_fps: Live Link Face timecode rate (None: inferred).
        fps: frame rate for files that number frames instead of timing them.

    Raises:
        InputError: unreadable file, malformed row (with its line number), unknown column.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: capture file not found")
    raw = read_file_limited(p, MAX_CAPTURE_BYTES, "capture")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"{p}: not UTF-8 text (byte {exc.start})") from None
    stripped = text.lstrip()
    if stripped.startswith("{") or p.suffix.lower() == ".json":
        return _read_json(text, p, fps)
    return _read_csv(text, p, timecode_fps, fps)


def _float(cell: str, p: Path, line: int, col: str) -> float:
    try:
        v = float(cell)
    except ValueError:
        raise InputError(f"{p}: line {line}: column {col!r} is not a number ({cell!r})") from None
    if not math.isfinite(v):
        raise InputError(f"{p}: line {line}: column {col!r} is {cell!r}, expected a finite "
                         "number")
    return v


def parse_timecode(cell: str, p: Path, line: int) -> tuple[float, float]:
    """``HH:MM:SS:FF.sss`` -> (whole seconds, frames incl. sub-frame); plain seconds -> (s, 0)."""
    parts = cell.strip().split(":")
    try:
        if len(parts) == 1:
            return float(parts[0]), 0.0
        if len(parts) == 4:
            h, m, s = int(parts[0]), int(parts[1]), int(parts[2])
            ff = float(parts[3])
            if not (0 <= m < 60 and 0 <= s < 61 and 0 <= ff < 121):
                raise ValueError
            return h * 3600.0 + m * 60.0 + s, ff
    except ValueError:
        pass
    raise InputError(f"{p}: line {line}: bad Timecode {cell!r} (expected HH:MM:SS:FF.sss or "
                     "seconds)")


def _columns(header: list[str], p: Path, skip: set[str]) -> tuple[list[tuple[int, tuple[str, ...]]],
                                                                   list[str]]:
    """Header -> [(column, ICT controls)], ignored names; unknown names are refused."""
    mapped, ignored, unknown = [], [], []
    rot = set(HEAD_COLUMNS) | {c for eye in EYE_COLUMNS for c in eye}
    for j, name in enumerate(header):
        low = name.strip().lower()
        if low in skip or low in rot:
            continue
        src = ict_sources(name)
        if src is None:
            unknown.append(name)
        elif not src:
            ignored.append(name)
        else:
            mapped.append((j, src))
    if unknown:
        raise InputError(f"{p}: line 1: unknown column(s) {', '.join(map(repr, unknown[:5]))} "
                         "(expected ICT or ARKit blendshape names)")
    seen: dict[str, str] = {}
    for j, src in mapped:
        for name in src:
            if name in seen:
                raise InputError(f"{p}: line 1: columns {seen[name]!r} and {header[j]!r} both "
                                 f"drive {name}")
            seen[name] = header[j]
    return mapped, ignored


def _assemble(values: np.ndarray, mapped: list[tuple[int, tuple[str, ...]]]
              ) -> tuple[np.ndarray, np.ndarray]:
    """(T, C) column values -> (T, K) ICT weights, (K,) given."""
    weights = np.zeros((len(values), len(ICT_NAMES)))
    given = np.zeros(len(ICT_NAMES), bool)
    for j, src in mapped:
        for name in src:
            weights[:, _ICT_INDEX[name]] = values[:, j]
            given[_ICT_INDEX[name]] = True
    return weights, given


def _rotations(values: np.ndarray, low: list[str]) -> tuple[np.ndarray | None, np.ndarray | None]:
    def cols(names: tuple[str, ...]) -> np.ndarray | None:
        if not all(n in low for n in names):
            return None
        return values[:, [low.index(n) for n in names]]

    head = cols(HEAD_COLUMNS)
    left, right = cols(EYE_COLUMNS[0]), cols(EYE_COLUMNS[1])
    eyes = np.stack([left, right], axis=1) if left is not None and right is not None else None
    return head, eyes


def _check_times(times: np.ndarray, p: Path, lines: np.ndarray) -> None:
    if len(times) == 0:
        raise InputError(f"{p}: the capture has no frames")
    bad = np.flatnonzero(np.diff(times) <= 0)
    if len(bad):
        i = int(bad[0]) + 1
        raise InputError(f"{p}: line {int(lines[i])}: time {times[i]:.6g} s does not increase "
                         f"(previous frame at {times[i - 1]:.6g} s)")
    if times[0] < 0:
        raise InputError(f"{p}: line {int(lines[0])}: negative time {times[0]:.6g} s")


def _read_csv(text: str, p: Path, timecode_fps: float | None, fps: float | None) -> Capture:
    rows = list(csv.reader(io.StringIO(text)))
    line_of = []  # csv.reader can span lines inside quotes; we refuse quoted newlines anyway
    if not rows or not rows[0]:
        raise InputError(f"{p}: line 1: empty CSV (expected a header row)")
    header = [h.strip() for h in rows[0]]
    low = [h.lower() for h in header]
    body = []
    for i, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue  # blank line
        if len(row) != len(header):
            raise InputError(f"{p}: line {i}: {len(row)} fields, the header has {len(header)}")
        body.append(row)
        line_of.append(i)
    lines = np.asarray(line_of, np.int64)
    if "timecode" in low:
        kind, tcol = "livelink", low.index("timecode")
        skip = {"timecode", "blendshapecount"}
    elif "time" in low:
        kind, tcol, skip = "time", low.index("time"), {"time"}
    elif "frame" in low:
        if not fps:
            raise InputError(f"{p}: the CSV numbers frames ('frame' column); give --fps")
        kind, tcol, skip = "frame", low.index("frame"), {"frame"}
    else:
        raise InputError(f"{p}: line 1: no Timecode, time or frame column (header starts "
                         f"{', '.join(header[:3])})")
    mapped, ignored = _columns(header, p, skip)
    num_cols = [j for j, h in enumerate(low) if h not in skip]
    values = np.zeros((len(body), len(header)))
    for r, (row, line) in enumerate(zip(body, line_of)):
        for j in num_cols:
            values[r, j] = _float(row[j], p, line, header[j])
    if kind == "livelink":
        if "blendshapecount" in low:
            bc = low.index("blendshapecount")
            for row, line in zip(body, line_of):
                _float(row[bc], p, line, header[bc])
        tc = np.array([parse_timecode(row[tcol], p, line) for row, line in zip(body, line_of)])
        rate = timecode_fps or _infer_rate(tc[:, 1]) if len(tc) else 60.0
        times = tc[:, 0] + tc[:, 1] / rate if len(tc) else np.zeros(0)
        times = times + np.where(times < (times[0] if len(times) else 0) - 43200, 86400.0, 0.0)
        if len(times):
            times = times - times[0]
    else:
        times = np.array([_float(row[tcol], p, line, header[tcol])
                          for row, line in zip(body, line_of)])
        if kind == "frame":
            times = times / float(fps)
    _check_times(times, p, lines)
    weights, given = _assemble(values, mapped)
    head, eyes = _rotations(values, low)
    return Capture(times=times, weights=weights, given=given, head=head, eyes=eyes,
                   source=str(p), ignored=ignored)


def _infer_rate(frames: np.ndarray) -> float:
    """Smallest standard timecode rate whose frame numbers cover the largest FF seen."""
    top = float(np.floor(frames.max())) if len(frames) else 0.0
    return float(next((r for r in TIMECODE_RATES if top < r), 60))


def _read_json(text: str, p: Path, fps: float | None) -> Capture:
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{p}: line {exc.lineno}: invalid JSON ({exc.msg})") from None
    if not isinstance(doc, dict):
        raise InputError(f"{p}: expected a JSON object with 'times'+'weights' or 'frames'")
    if "frames" in doc:
        frames = doc["frames"]
        if not isinstance(frames, list):
            raise InputError(f"{p}: 'frames' must be a list")
        rate = doc.get("fps", fps)
        names: list[str] = []
        for i, fr in enumerate(frames):
            if not isinstance(fr, dict):
                raise InputError(f"{p}: frame {i}: expected an object of name -> weight")
            names += [k for k in fr if k not in ("time", "head") and k not in names]
        if any("time" not in fr for fr in frames) and not rate:
            raise InputError(f"{p}: frames without 'time' need 'fps' in the file or --fps")
        times = [_json_num(fr.get("time", i / rate if rate else 0.0), p, f"frame {i} time")
                 for i, fr in enumerate(frames)]
        cols = {n: [_json_num(fr.get(n, 0.0), p, f"frame {i} {n!r}") for i, fr in
                    enumerate(frames)] for n in names}
        head = doc.get("head")
        if head is None and frames and all("head" in fr for fr in frames):
            head = [fr["head"] for fr in frames]
    else:
        if "times" not in doc or not isinstance(doc.get("weights"), dict):
            raise InputError(f"{p}: expected 'times' and 'weights' (object of name -> list), "
                             "or 'frames'")
        times = doc["times"]
        if not isinstance(times, list):
            raise InputError(f"{p}: 'times' must be a list of seconds")
        times = [_json_num(t, p, f"times[{i}]") for i, t in enumerate(times)]
        cols = {}
        for n, col in doc["weights"].items():
            if not isinstance(col, list) or len(col) != len(times):
                raise InputError(f"{p}: weights[{n!r}] must be a list of {len(times)} numbers")
            cols[n] = [_json_num(v, p, f"weights[{n!r}][{i}]") for i, v in enumerate(col)]
        head = doc.get("head")
    t = np.asarray(times, np.float64)
    _check_times(t, p, np.arange(len(t)))
    header = list(cols)
    mapped, ignored = _columns(header, p, set())
    values = np.array([cols[n] for n in header], np.float64).T.reshape(len(t), len(header))
    weights, given = _assemble(values, mapped)
    head_arr = None
    if head is not None:
        try:
            head_arr = np.asarray(head, np.float64)
        except (TypeError, ValueError):
            raise InputError(f"{p}: 'head' must be a list of [yaw, pitch, roll]") from None
        if head_arr.shape != (len(t), 3) or not np.isfinite(head_arr).all():
            raise InputError(f"{p}: 'head' has shape {head_arr.shape}, expected ({len(t)}, 3) "
                             "finite radians")
    return Capture(times=t, weights=weights, given=given, head=head_arr, source=str(p),
                   ignored=ignored)


def _json_num(v: Any, p: Path, what: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise InputError(f"{p}: {what} is {v!r}, expected a finite number")
    return float(v)
