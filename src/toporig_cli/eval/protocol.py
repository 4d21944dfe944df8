"""Run methods over a built data set's split and score them with the §4.1 protocol.

Protocol (``eval.metrics``): displacement fields; every neutral standardized to a 240 mm head,
where height is the neutral's extent along its up axis, whatever parts the mesh includes
(``Sample.head_height``); only vertices whose reference displacement exceeds 0.01 mm count
(and again > 1 mm, the moving region); coordinate-wise MAE and Q95 of per-vertex Euclidean
error per identity-control pair, averaged equally over pairs, per stream ("ict": ICT common
topology; "transfer": remeshed, topology-diverse) and over both ("all"). Zero displacement is
always scored, and every method is also given as a fraction of zero's on the same pairs.
Only controls supervised in a sample (``Sample.control_mask``) are scored there.

Seconds per head time ``Method.predict`` alone: the landmarks are the data set's (detected
once at build time) and model / ICT loading is excluded.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from toporig_cli.data.dataset import DataDir, Sample
from toporig_cli.errors import DataError, batch_error
from toporig_cli.eval.baselines import Head, Method
from toporig_cli.eval.metrics import (MASK_MM, MOVING_MASK_MM, PairError, folded_or_torn,
                                      fraction_of, pair_errors, summarize, vertex_error_mm)

MASKS_MM: tuple[float, ...] = (MASK_MM, MOVING_MASK_MM)
MASK_KEYS: tuple[str, ...] = ("mask_0.01mm", "mask_1mm")
STREAMS: tuple[str, ...] = ("ict", "transfer", "all")
MAP_CONTROLS: tuple[str, ...] = ("jawOpen", "mouthSmile_L", "eyeBlink_L", "browInnerUp_L")
"""Controls drawn in the error maps (when supervised in the sample)."""
MAP_SCALE_MM = 15.0


@dataclass
class PairRecord:
    """One method's errors on one identity-control pair, one ``PairError`` per mask."""

    method: str
    sample: str
    identity: int
    stream: str
    control: str
    errors: tuple[PairError, ...]
    torn: bool = False  # the predicted target folds or tears the mesh (``folded_or_torn``)


@dataclass
class ErrorMap:
    """What an error-map render needs for one sample and control.

    vertices: (V, 3); faces: (F, 3); ref_mm: (V,) reference displacement length in mm;
    errors: method -> (V,) per-vertex Euclidean error in mm.
    """

    sample: str
    stream: str
    control: str
    vertices: np.ndarray
    faces: np.ndarray
    up: np.ndarray
    forward: np.ndarray
    ref_mm: np.ndarray
    errors: dict[str, np.ndarray] = field(default_factory=dict)
    focus: np.ndarray | None = None  # (L, 3) points the camera frames (landmarks), or None


@dataclass
class EvalRun:
    """Everything one evaluation measured."""

    methods: tuple[str, ...]
    records: list[PairRecord]
    seconds: dict[str, list[tuple[str, float]]]  # method -> [(stream, seconds per head)]
    failures: list[tuple[str, str, str]]  # (method, sample, message)
    maps: list[ErrorMap]
    settings: dict


def sample_head(sample: Sample) -> Head:
    """A data-set sample's neutral as a method input (landmarks None when none were found)."""
    lm = np.asarray(sample.landmarks, np.float64)
    return Head(vertices=np.asarray(sample.vertices, np.float64),
                faces=np.asarray(sample.faces, np.int64),
                landmarks=lm if np.isfinite(lm).all(1).sum() >= 4 else None,
                up=np.asarray(sample.up, np.float64),
                forward=np.asarray(sample.forward, np.float64),
                name=sample.id)


def face_focus(landmarks: np.ndarray | None) -> np.ndarray | None:
    """The finite landmarks (N, 3) for framing renders on the face, or None."""
    if landmarks is None:
        return None
    ok = np.isfinite(landmarks).all(1)
    return landmarks[ok] if ok.sum() >= 4 else None


def split_records(data: DataDir, split: str, limit: int | None = None,
                  streams: tuple[str, ...] = ("ict", "transfer")) -> list[dict]:
    """Records of ``split`` for the first ``limit`` identities (sorted ids), both streams."""
    recs = [r for r in data.records_for(split) if r["stream"] in streams]
    if not recs:
        raise DataError(f"{data.root}: no samples in split {split!r}")
    ids = sorted({int(r["identity"]) for r in recs})
    if limit is not None:
        ids = ids[:max(1, limit)]
    keep = set(ids)
    return sorted((r for r in recs if int(r["identity"]) in keep),
                  key=lambda r: (int(r["identity"]), r["stream"]))


def score_sample(sample: Sample, controls: tuple[str, ...], method: str, pred: np.ndarray,
                 masks_mm: tuple[float, ...] = MASKS_MM) -> list[PairRecord]:
    """PairRecords of (K, V, 3) ``pred`` against the sample's supervised targets."""
    out = []
    for k in np.flatnonzero(sample.control_mask):
        ref = sample.deltas[k].astype(np.float64)
        out.append(PairRecord(method, sample.id, sample.identity, sample.stream, controls[k],
                              pair_errors(pred[k], ref, sample.mm_scale, masks_mm),
                              folded_or_torn(sample.vertices, sample.faces, pred[k],
                                             sample.mm_scale)))
    return out


def evaluate_data(data: DataDir, methods: list[Method], split: str = "test",
                  limit: int | None = None, map_samples: int = 2,
                  map_controls: tuple[str, ...] = MAP_CONTROLS,
                  on_progress: Callable[[int, int, str], None] | None = None) -> EvalRun:
    """Run every method on every sample of the split's first ``limit`` identities.

    A method that raises on a sample is recorded in ``failures`` (``errors.batch_error``: its
    message, or "internal error: ..." for a bug) and scored without that sample (its fractions of zero use the same pairs, see ``summary``).
    """
    records_in = split_records(data, split, limit)
    controls = data.controls
    names = tuple(m.name for m in methods)
    run = EvalRun(methods=names, records=[], seconds={n: [] for n in names}, failures=[],
                  maps=[], settings={"data": str(data.root), "split": split, "limit": limit,
                                     "identities": sorted({int(r["identity"])
                                                           for r in records_in}),
                                     "samples": len(records_in), "masks_mm": list(MASKS_MM)})
    total = len(records_in) * len(methods)
    done = 0
    for si, rec in enumerate(records_in):
        sample = data.load(rec)
        head = sample_head(sample)
        emap = []
        if si < map_samples:
            for c in map_controls:
                k = controls.index(c) if c in controls else -1
                if k >= 0 and sample.control_mask[k]:
                    ref = sample.deltas[k].astype(np.float64)
                    emap.append((k, ErrorMap(sample.id, sample.stream, c, head.vertices,
                                             head.faces, head.up, head.forward,
                                             np.linalg.norm(ref, axis=1) * sample.mm_scale,
                                             focus=face_focus(head.landmarks))))
        for m in methods:
            t0 = time.perf_counter()
            try:
                pred = m.predict(head, controls)
            except Exception as exc:  # noqa: BLE001 - one method's bug must not lose the run
                run.failures.append((m.name, sample.id, batch_error(exc)))
                pred = None
            dt = time.perf_counter() - t0
            done += 1
            if on_progress:
                on_progress(done, total, f"{m.name} {sample.id} {dt:.1f} s")
            if pred is None:
                continue
            run.seconds[m.name].append((sample.stream, dt))
            run.records.extend(score_sample(sample, controls, m.name, pred))
            for k, em in emap:
                em.errors[m.name] = vertex_error_mm(pred[k], sample.deltas[k].astype(np.float64),
                                                    sample.mm_scale)
        run.maps.extend(em for _, em in emap)
    return run


def _key(r: PairRecord) -> tuple[str, str]:
    return (r.sample, r.control)


def summary(run: EvalRun) -> dict:
    """{"methods": {method: {stream: {mask_key: {mae_mm, q95_mm, pairs, mae_frac, q95_frac},
    "torn_share": share of pairs whose target folds or tears}}},
    "seconds_per_head": {method: {stream: mean s}}, "per_control": [...rows], "failures": [...]}.

    Fractions compare with zero displacement on exactly the pairs the method was scored on.
    """
    by_method: dict[str, list[PairRecord]] = {m: [] for m in run.methods}
    for r in run.records:
        by_method.setdefault(r.method, []).append(r)
    zero = {_key(r): r for r in by_method.get("zero", [])}
    out: dict = {"methods": {}, "seconds_per_head": {}, "per_control": [],
                 "failures": [{"method": m, "sample": s, "error": e} for m, s, e in run.failures]}
    for m in run.methods:
        recs = by_method.get(m, [])
        zrecs = [zero[_key(r)] for r in recs if _key(r) in zero]
        res: dict = {}
        for stream in STREAMS:
            sel = [r for r in recs if stream == "all" or r.stream == stream]
            zsel = [z for z in zrecs if stream == "all" or z.stream == stream]
            res[stream] = {}
            for j, mk in enumerate(MASK_KEYS):
                s = summarize([r.errors[j] for r in sel])
                z = summarize([r.errors[j] for r in zsel])
                res[stream][mk] = {**s, **fraction_of(s, z)}
            res[stream]["torn_share"] = float(np.mean([r.torn for r in sel])) if sel else \
                float("nan")
        out["methods"][m] = res
        secs = run.seconds.get(m, [])
        out["seconds_per_head"][m] = {
            stream: (float(np.mean(v)) if (v := [t for s, t in secs
                                                 if stream == "all" or s == stream])
                     else float("nan")) for stream in STREAMS}
        controls = list(dict.fromkeys(r.control for r in recs))
        for stream in STREAMS:
            for c in controls:
                sel = [r for r in recs
                       if r.control == c and (stream == "all" or r.stream == stream)]
                if not sel:
                    continue
                zsel = [zero[_key(r)] for r in sel if _key(r) in zero]
                row = {"method": m, "stream": stream, "control": c}
                for j, mk in enumerate(MASK_KEYS):
                    s = summarize([r.errors[j] for r in sel])
                    z = summarize([r.errors[j] for r in zsel])
                    row.update({f"{mk}_mae_mm": s["mae_mm"], f"{mk}_q95_mm": s["q95_mm"],
                                f"{mk}_pairs": s["pairs"], f"{mk}_zero_mae_mm": z["mae_mm"],
                                f"{mk}_zero_q95_mm": z["q95_mm"]})
                out["per_control"].append(row)
    return out
