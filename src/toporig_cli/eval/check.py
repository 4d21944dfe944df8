"""``toporig check``: a perceptual self-check of a rig that needs no reference rig.

Dimension letters: K targets, V welded vertices, F faces, N categories (51 ARKit names).

For every morph target the neutral and the target at weight 1 are rendered frontally, framed
on the face (``RENDER_SIZE`` px, the landmarks pipeline's face framing), and MediaPipe's
blendshape classifier scores both. A target's *rise* is target-minus-neutral per category;
the control's intended category (``classifier_category``: ICT ``_L/_R`` and ARKit
names, ``browInnerUp_L/_R`` and ``cheekPuff_L/_R`` -> their single ARKit category) should rise
the most.

Result of one control, first match wins:

- ``not checkable``: the classifier has no usable category for it (``tongueOut`` is not among
  its outputs; ``BLIND`` categories it never scores above zero; unknown names). Excluded from
  the score.
- ``dead``: the largest displacement is under ``DEAD_FRACTION`` of the face height.
- ``no face``: the classifier finds no face on the target render.
- ``swap``: the mirrored category (Left <-> Right) rose more than the intended one by at least
  ``RISE``.
- ``miss``: the intended category is not among the 3 largest rises, or rose less than ``RISE``.
- ``pass`` otherwise. Rig score = passing / checkable controls.

A control defined over another (``controls.POSED_OVER``: mouthClose over jawOpen) is rendered,
scored and tested for folds posed over its base, and rises from the base's render.

Left/right: ICT and ARKit "Left" is the subject's left. MediaPipe's "Left" categories are the
subject's left too on an unmirrored frontal render (the subject's left on the image's right),
so the intended category is used as it is. Measured on the shipped model's rig of
``examples/head.glb``: browOuterUp_L, whose displacement lies 3.8 cm toward the subject's left
(image right), raised browOuterUpLeft by 0.32 and browOuterUpRight by 0.01; eyeSquint_L (2.8 cm
left) raised eyeSquintLeft 0.17 against 0.05. Its eyeBlink_L is nearly still (0.27 mm) and
cannot decide; painting the image-right eye shut raised eyeBlinkLeft (+0.024 against +0.003).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from toporig_cli import controls as ctl
from toporig_cli.controls import _mirror_name
from toporig_cli.core.weld import WeldedMesh
from toporig_cli.errors import InputError, LandmarkError
from toporig_cli.landmarks.schema import LandmarkSet

RISE = 0.05
"""A category must rise by at least this much (classifier score, 0-1) to count; a mirrored
category rising this much more than the intended one is a left/right swap."""

RENDER_SIZE = 512
FACE_MARGIN = 1.5
"""Renders are framed on the detected landmarks with this margin (as the landmarks pipeline
re-frames a small face), so the face spans about RENDER_SIZE / FACE_MARGIN pixels."""
DEAD_FRACTION = 0.003
"""A target whose largest displacement is under this fraction of the face height (landmark
extent along up) is dead: about one pixel at the check's framing (512 px / 1.5 margin)."""
TOP = 3
"""The intended category must be among this many largest rises to pass."""
BLIND = frozenset({"cheekPuff", "cheekSquintLeft", "cheekSquintRight", "noseSneerLeft",
                   "noseSneerRight"})
"""Categories MediaPipe's classifier outputs but does not see: on the 54 renders of the example
rig their largest score was 0.0005 (cheekPuff) and 0.0 (the others), also for their own shapes;
reported upstream as google-ai-edge/mediapipe issues 4436 (cheekPuff) and 4450 (noseSneer)."""


def classifier_category(ict_or_arkit: str) -> str | None:
    """The MediaPipe blendshape category of a control name (ICT or ARKit), or None."""
    ict = ctl.to_ict_name(ict_or_arkit)
    if ict is not None:
        arkit = ctl.BY_NAME[ict].arkit
    else:
        arkit = {a.lower(): a for a in ctl.ARKIT_NAMES}.get(ict_or_arkit.lower())
        if arkit is None:
            return None
    if arkit in ("browInnerUpLeft", "browInnerUpRight"):
        return "browInnerUp"
    if arkit in ("cheekPuffLeft", "cheekPuffRight"):
        return "cheekPuff"
    return None if arkit == "tongueOut" else arkit


@dataclass
class LoadedRig:
    """A rigged file ready to check: its welded neutral, targets, shading and landmarks.

    Attributes:
        path: the file; vertices (V, 3), faces (F, 3): the welded neutral.
        names: (K,) target names; deltas: (K, V, 3) world displacements.
        shading: ``render`` keyword arguments (vertex colours / texture).
        landmarks: detected on the neutral (frame and face framing).
        welded: the welded neutral itself, for finding its eyes (``eval.lid_closure``);
            None: the blinks' closure is not measured.
    """

    path: Path
    vertices: np.ndarray
    faces: np.ndarray
    names: list[str]
    deltas: np.ndarray
    shading: dict
    landmarks: LandmarkSet
    welded: WeldedMesh | None = None

    @property
    def face_height(self) -> float:
        """Extent of the valid landmarks along up (forehead to chin), in the file's units."""
        h = self.landmarks.points[self.landmarks.valid] @ self.landmarks.up
        return float(h.max() - h.min())


@dataclass
class ControlCheck:
    """One target's verdict.

    Attributes:
        control: the target name; category: its intended classifier category (None: none).
        status: "pass", "swap", "miss", "dead", "no face" or "not checkable".
        rise: the intended category's score rise (None when not measured).
        rank: its place among the rises (1 = rose the most).
        top: the ``TOP`` largest rises as (category, rise).
        mirror_rise: the mirrored category's rise (None for unsided categories).
        displacement: the largest displacement, in units of the check's scale (the face
            height for ``toporig check``, mm in ``toporig eval --reference``).
    """

    control: str
    category: str | None
    status: str
    rise: float | None = None
    rank: int | None = None
    top: list[tuple[str, float]] | None = None
    mirror_rise: float | None = None
    displacement: float = 0.0

    @property
    def passed(self) -> bool:
        """The control passes the check."""
        return self.status == "pass"


@dataclass
class CheckReport:
    """All controls of one rig and its score (passing share of checkable controls)."""

    file: str
    rows: list[ControlCheck]
    blinks_open: dict[str, float] = field(default_factory=dict)
    """Per blink target, the share of its eye a front view still sees at full weight
    (``eval.lid_closure``; 0: shut)."""
    torn: list[str] = field(default_factory=list)
    """The targets that fold or tear (``eval.metrics.folded_or_torn``: more than 0.5% of the
    moving faces flipped, or an edge stretched past 3x)."""

    @property
    def checkable(self) -> list[ControlCheck]:
        """The rows that count toward the score."""
        return [r for r in self.rows if r.status != "not checkable"]

    @property
    def score(self) -> float:
        """Share of checkable controls that pass (NaN when none is checkable)."""
        rows = self.checkable
        return float(np.mean([r.passed for r in rows])) if rows else float("nan")

    def summary(self) -> str:
        """One line: the score and the failing controls."""
        rows = self.checkable
        fails = [f"{r.control} ({r.status})" for r in rows if not r.passed]
        unseen = len(self.rows) - len(rows)
        shut = ", ".join(f"{n} {100 * v:.0f}%" for n, v in self.blinks_open.items())
        return (f"score {self.score:.2f}: {len(rows) - len(fails)} of {len(rows)} checkable "
                f"controls pass, {unseen} not checkable"
                + (f"; failing: {', '.join(fails)}" if fails else "")
                + (f"; eye left showing at full blink: {shut}" if shut else "")
                + (f"; fold or tear: {', '.join(self.torn)}" if self.torn else ""))

    def to_json(self) -> dict:
        """A JSON-ready dict: file, score, counts, rows and the rule constants."""
        rows = self.checkable
        return {"file": self.file, "score": self.score,
                "passed": sum(r.passed for r in rows), "checkable": len(rows),
                "not_checkable": [r.control for r in self.rows if r.status == "not checkable"],
                "rule": {"top": TOP, "min_rise": RISE, "swap_margin": RISE,
                         "dead_fraction_of_face_height": DEAD_FRACTION,
                         "render_size": RENDER_SIZE},
                "blinks_open": dict(self.blinks_open), "torn": list(self.torn),
                "rows": [asdict(r) for r in self.rows]}


def load_rig(path: Path, up: np.ndarray | None = None, forward: np.ndarray | None = None
             ) -> LoadedRig:
    """Read a rigged glTF/GLB (``rig.preview.read_rigged``) and detect the landmarks on its
    neutral (orientation searched unless ``up``/``forward`` are given), as ``toporig preview``
    does."""
    from toporig_cli.landmarks.pipeline import asset_shading, detect_landmarks_full
    from toporig_cli.rig.preview import read_rigged

    asset, mesh, names, deltas = read_rigged(path)
    shading = asset_shading(asset, mesh)
    det = detect_landmarks_full(mesh.vertices, mesh.faces, up=up, forward=forward, **shading)
    return LoadedRig(Path(path), mesh.vertices, mesh.faces, names, deltas, shading,
                     det.landmarks, mesh)


def select(rig: LoadedRig, controls: Sequence[str] | None) -> list[int]:
    """Indices of the targets named in ``controls`` (all when None)."""
    if controls is None:
        return list(range(len(rig.names)))
    sel = [i for i, n in enumerate(rig.names) if n in controls]
    if not sel:
        raise InputError(f"{rig.path}: none of {', '.join(controls)} is a target here "
                         f"(it has {', '.join(rig.names[:6])}, ...)")
    return sel


def check_rig(rig: LoadedRig, controls: Sequence[str] | None = None,
              on_target: Callable[[str], None] | None = None) -> CheckReport:
    """Render and classify the neutral and each selected target, framed on the face; see the
    module docstring for the rule. ``on_target(name)`` is called after each target."""
    from toporig_cli.landmarks.camera import frame_mesh

    lm = rig.landmarks
    cam = frame_mesh(rig.vertices, lm.up, lm.forward, width=RENDER_SIZE, height=RENDER_SIZE,
                     margin=FACE_MARGIN, focus=lm.points[lm.valid])
    sel = select(rig, controls)
    rests = [ctl.rest_pose(rig.names[i], rig.names, rig.deltas) for i in sel]
    rows = check_targets(rig.vertices, rig.faces, [rig.names[i] for i in sel], rig.deltas[sel],
                         cam, rig.face_height, DEAD_FRACTION, rig.shading, on_target, rests)
    if rows is None:
        raise LandmarkError(f"{rig.path}: the blendshape classifier finds no face on the "
                            "neutral render")
    from toporig_cli.eval.metrics import folded_or_torn, mm_scale

    names = [rig.names[i] for i in sel]
    shut = {}
    if rig.welded is not None:
        from toporig_cli.eval.lid_closure import blinks_left_open

        shut = blinks_left_open(rig.welded, lm, names, rig.deltas[sel])
    scale = mm_scale(lm.head_height)
    torn = [n for n, d, rest in zip(names, rig.deltas[sel], rests)
            if folded_or_torn(rig.vertices if rest is None else rig.vertices + rest, rig.faces,
                              d, scale)]
    return CheckReport(str(rig.path), rows, shut, torn)


def check_targets(vertices: np.ndarray, faces: np.ndarray, names: Sequence[str],
                  deltas: np.ndarray, camera, scale: float, dead_below: float,
                  shading: dict | None = None,
                  on_target: Callable[[str], None] | None = None,
                  rests: Sequence[np.ndarray | None] | None = None
                  ) -> list[ControlCheck] | None:
    """The check's verdict for each target (names (K,), deltas (K, V, 3)) seen through
    ``camera``; displacements are measured in units of ``scale`` and a target moving less than
    ``dead_below`` of them is dead. A target with a rest pose (``rests``, (V, 3) or None each;
    by default ``controls.rest_pose`` among these targets) rises from that pose, not from the
    neutral. None when the classifier finds no face on the neutral."""
    from toporig_cli.landmarks.detect import shared_detector
    from toporig_cli.landmarks.render import RayTarget, render

    det = shared_detector(blendshapes=True)
    shading = shading or {}

    def scores(v: np.ndarray) -> dict[str, float] | None:
        img = render(None, None, camera, target=RayTarget(v, faces), **shading).rgb
        return det.detect_blendshapes(img)

    base = scores(vertices)
    if base is None:
        return None
    cats = [c for c in base if c != "_neutral"]
    seen = set(cats) - BLIND
    size = np.linalg.norm(deltas, axis=2).max(1) / scale if len(deltas) else np.zeros(0)
    if rests is None:
        rests = [ctl.rest_pose(n, names, deltas) for n in names]
    rows = []
    for name, d, disp, rest in zip(names, deltas, size.tolist(), rests):
        cat = classifier_category(name)
        row = ControlCheck(name, cat, "not checkable", displacement=disp)
        rows.append(row)
        if cat in seen and disp < dead_below:
            row.status = "dead"
        elif cat in seen:
            start = base if rest is None else scores(vertices + rest)
            got = None if start is None else scores(vertices + (d if rest is None else rest + d))
            row.status = "no face" if got is None else _verdict(row, cat, cats, start, got)
        if on_target is not None:
            on_target(name)
    return rows


def _verdict(row: ControlCheck, cat: str, cats: list[str], base: dict[str, float],
             got: dict[str, float]) -> str:
    """Fill ``row``'s rise/rank/top/mirror from the classifier's scores; return the status."""
    rise = np.array([got[c] - base[c] for c in cats])
    order = np.argsort(-rise, kind="stable")
    k = cats.index(cat)
    row.rise = float(rise[k])
    row.rank = int(np.nonzero(order == k)[0][0]) + 1
    row.top = [(cats[j], float(rise[j])) for j in order[:TOP]]
    mirror = _mirror_name(cat)
    if mirror != cat and mirror in cats:
        row.mirror_rise = float(rise[cats.index(mirror)])
        if row.mirror_rise >= row.rise + RISE:
            return "swap"
    return "pass" if row.rank <= TOP and row.rise >= RISE else "miss"


def reason(row: ControlCheck) -> str:
    """A short human reason for a row's status."""
    if row.status == "pass":
        return "pass"
    if row.status == "swap":
        return f"swap: {_mirror_name(row.category)} rose {row.mirror_rise:+.2f}"
    if row.status == "miss":
        return (f"miss: rank {row.rank}" if row.rank > TOP
                else f"miss: rise under {RISE:.2f}")
    if row.status == "dead":
        return f"dead: moves {row.displacement:.4f} of the face"
    if row.status == "not checkable":
        return "not checkable" + ("" if row.category is None else " (classifier blind)")
    return row.status


def check_markdown(report: CheckReport) -> str:
    """The report as a Markdown table plus the score line."""
    lines = [f"# toporig check: {Path(report.file).name}", "",
             "| control | category | rise | rank | top-1 | result |",
             "|---|---|---:|---:|---|---|"]
    for r in report.rows:
        top1 = f"{r.top[0][0]} {r.top[0][1]:+.2f}" if r.top else ""
        lines.append(f"| {r.control} | {r.category or ''} | "
                     f"{'' if r.rise is None else f'{r.rise:+.3f}'} | {r.rank or ''} | {top1} | "
                     f"{reason(r)} |")
    return "\n".join(lines + ["", report.summary(), ""])


def check_sheet(rig: LoadedRig, report: CheckReport) -> np.ndarray:
    """A contact sheet (``rig.preview.contact_sheet``) of the neutral and each checked target,
    labelled with its status; the title carries the score. Returns (H, W, 3) uint8 RGB."""
    from toporig_cli.rig.preview import contact_sheet, posed_targets

    sel = select(rig, [r.control for r in report.rows])
    status = {r.control: r.status for r in report.rows}
    names, rests = posed_targets(rig.names, rig.deltas, sel)
    labels = [f"{name}: {status[rig.names[i]].replace('not checkable', 'n/a')}"
              for i, name in zip(sel, names)]
    lm = rig.landmarks
    uv = rig.shading.get("uv")
    return contact_sheet(rig.vertices, rig.faces, rig.deltas[sel], labels, lm.up, lm.forward,
                         focus=lm.points[lm.valid],
                         vertex_colors=rig.shading.get("vertex_colors"), uv=uv,
                         texture=rig.shading.get("texture") if uv is not None else None,
                         title=f"{rig.path.name}: score {report.score:.2f} "
                         f"({len(report.checkable)} checkable)", rests=rests)


__all__ = ["BLIND", "CheckReport", "ControlCheck", "LoadedRig", "check_markdown", "check_rig",
           "check_sheet", "load_rig", "reason", "select"]
