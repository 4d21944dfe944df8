"""The transfer's own error, measured against a known answer: remeshed identities whose every
new vertex has a known source point (``data.transfer.provenance_remesh``), moved off the surface
as a real remesh or fit does, transferred, and compared (paper App. A; decides which controls
stream 2 drops, ``controls.STREAM2_DROPPED``). Written as ``transfer_error.md`` / ``.json`` by
``data build``.

Dimension letters: K controls, M target vertices.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toporig_cli.controls import ICT_NAMES
from toporig_cli.core.geometry import vertex_normals
from toporig_cli.data.transfer import (TransferConfig, barycentric_truth, provenance_remesh,
                                       source_lip_sides, transfer)
from toporig_cli.prior.surface import closest_on_surface


def perturb_surface(v: np.ndarray, f: np.ndarray, rng: np.random.Generator,
                    smooth_iters: int = 2, amplitude: float = 0.05) -> np.ndarray:
    """Move a mesh's vertices (M, 3) off their surface the way a real remesh or fit does:
    uniform Laplacian smoothing (shrinks lips and lids) plus a smooth random normal offset of
    about ``amplitude``. The vertices keep their identity, so their known answer stays valid."""
    import scipy.sparse as sp

    rows = np.concatenate([f[:, 0], f[:, 1], f[:, 2], f[:, 1], f[:, 2], f[:, 0]])
    cols = np.concatenate([f[:, 1], f[:, 2], f[:, 0], f[:, 0], f[:, 1], f[:, 2]])
    adj = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(len(v), len(v))).tocsr()
    adj.data[:] = 1.0
    deg = np.maximum(np.asarray(adj.sum(axis=1)).ravel(), 1.0)
    out = v.copy()
    for _ in range(smooth_iters):
        out = out + 0.5 * (adj @ out / deg[:, None] - out)
    n = vertex_normals(out, f)
    field = np.zeros(len(v))
    lo, hi = v.min(0), v.max(0)
    for _ in range(12):
        c = rng.uniform(lo, hi)
        r = rng.uniform(1.0, 4.0)
        field += rng.normal() * np.exp(-np.sum((v - c) ** 2, axis=1) / (2 * r * r))
    field *= amplitude / max(float(np.abs(field).max()), 1e-12)
    return out + n * field[:, None]


def naive_transfer(src_v: np.ndarray, src_f: np.ndarray, src_deltas: np.ndarray,
                   tgt_v: np.ndarray) -> np.ndarray:
    """Plain closest-point barycentric transfer (no part, normal, lip or eye constraints)."""
    face, bary, _, _ = closest_on_surface(src_v, src_f, tgt_v, None, None, k=16)
    return barycentric_truth(src_deltas, src_f, face, bary).astype(np.float32)


@dataclass
class TransferErrorStats:
    """Per control (K,): mean error over moving vertices, p95, max (mm at 240 mm head), the
    relative error sum|err| / sum|truth|, and the same for the naive transfer."""

    names: tuple[str, ...]
    mean_mm: np.ndarray
    p95_mm: np.ndarray
    max_mm: np.ndarray
    relative: np.ndarray
    naive_mean_mm: np.ndarray
    naive_relative: np.ndarray
    truth_p95_mm: np.ndarray
    cases: list[dict]


def measure_transfer_error(model, names: tuple[str, ...], num_identities: int = 4,
                           seed: int = 12345, ops: tuple[str, ...] = ("isotropic", "decimate",
                                                                      "decimate_subdiv",
                                                                      "mixed"),
                           target_vertices: int = 6000, amplitude: float = 0.05,
                           smooth_iters: int = 2,
                           cfg: TransferConfig = TransferConfig()) -> TransferErrorStats:
    """Remesh sampled identities (full skin + eyes + mouth) with known source points, move the
    result off the surface as a real remesh/fit does (``perturb_surface``), transfer, and compare
    against the ICT deltas evaluated at the vertices' exact source points. Errors are in mm at a
    240 mm head height (of the full ICT head)."""
    from toporig_cli.data import identities as idn
    from toporig_cli.data import variants as var
    from toporig_cli.data.remesh import RemeshSpec

    kidx = np.array([ICT_NAMES.index(n) for n in names])
    spec = var.VariantSpec(groups=("skin", "mouth_socket", "gums_tongue", "teeth", "eyeballs",
                                   "eye_sockets"))
    variant = var.make_variant(model, spec)
    vid = variant.vertex_ids
    groups = var.vertex_groups(model)[vid]
    side = source_lip_sides(model.expression("jawOpen"), int(model.landmarks68[66]))[vid]
    jaw = model.expression("jawOpen")[vid].astype(np.float64)
    rng = np.random.default_rng(seed)
    err_sum = np.zeros(len(names))
    nerr_sum = np.zeros(len(names))
    truth_sum = np.zeros(len(names))
    counts = np.zeros(len(names))
    errs: list[list[np.ndarray]] = [[] for _ in names]
    truths: list[list[np.ndarray]] = [[] for _ in names]
    nmean = np.zeros(len(names))
    cases = []
    for i in range(num_identities):
        person = idn.sample_identity(model, rng)
        src_v = person.neutral[vid]
        src_d = person.deltas[kidx][:, vid]
        h = float(np.ptp(person.neutral[:, 1]))
        mm = 240.0 / h  # cm -> mm at a 240 mm head: x cm * 10 * 24 / (10 h)
        for op in ops:
            rs = RemeshSpec(op, target_vertices, {"subdiv": "loop", "seed": i})
            q0, nf, face, bary = provenance_remesh(src_v, variant.faces, groups, 1.0 * jaw, rs)
            truth = barycentric_truth(src_d, variant.faces, face, bary)
            q0 = perturb_surface(q0, nf, rng, smooth_iters, amplitude)
            pred, _ = transfer(src_v, variant.faces, src_d, groups, q0, nf, names,
                               src_side=side, landmarks68=person.neutral[model.landmarks68],
                               cfg=cfg)
            naive = naive_transfer(src_v, variant.faces, src_d, q0)
            e = np.linalg.norm(pred - truth, axis=2) * mm  # (K, M)
            ne = np.linalg.norm(naive - truth, axis=2) * mm
            t = np.linalg.norm(truth, axis=2) * mm
            moving = (t > 0.1) | (np.linalg.norm(pred, axis=2) * mm > 0.1)
            for k in range(len(names)):
                errs[k].append(e[k][moving[k]])
                truths[k].append(t[k][t[k] > 0.1])
                nmean[k] += ne[k][moving[k]].sum()
            err_sum += e.sum(1)
            nerr_sum += ne.sum(1)
            truth_sum += t.sum(1)
            counts += moving.sum(1)
            cases.append({"identity": i, "op": op, "vertices": int(len(q0)),
                          "mean_mm_all_controls": float(e.mean())})
    cat = [np.concatenate(x) if x else np.zeros(1) for x in errs]
    tcat = [np.concatenate(x) if x else np.zeros(1) for x in truths]
    safe = np.maximum(counts, 1)
    return TransferErrorStats(
        names=names,
        mean_mm=np.array([c.mean() if c.size else 0.0 for c in cat]),
        p95_mm=np.array([np.percentile(c, 95) if c.size else 0.0 for c in cat]),
        max_mm=np.array([c.max() if c.size else 0.0 for c in cat]),
        relative=err_sum / np.maximum(truth_sum, 1e-12),
        naive_mean_mm=nmean / safe,
        naive_relative=nerr_sum / np.maximum(truth_sum, 1e-12),
        truth_p95_mm=np.array([np.percentile(c, 95) if c.size else 0.0 for c in tcat]),
        cases=cases)


def select_unreliable(stats: TransferErrorStats, count: int = 4) -> tuple[str, ...]:
    """The ``count`` controls with the largest relative transfer error, in ICT order."""
    worst = set(np.argsort(-stats.relative)[:count].tolist())
    return tuple(n for i, n in enumerate(stats.names) if i in worst)


def transfer_report(stats: TransferErrorStats, dropped: tuple[str, ...],
                    settings: dict) -> tuple[str, dict]:
    """Markdown table and JSON record of a transfer-error measurement."""
    order = np.argsort(-stats.relative)
    measured = select_unreliable(stats, len(dropped) or 4)
    lines = [
        "# Transfer error (known answer)", "",
        "Each case: a sampled identity (skin, mouth socket, teeth, gums, eyes) is remeshed in a "
        "mouth-open pose, so every new vertex has a known source point on the ICT triangles; "
        "the vertices are carried back to the neutral and moved off the surface the way a real "
        f"remesh or fit does (Laplacian smoothing x{settings.get('smooth_iters')}, smooth normal "
        f"offset up to {settings.get('amplitude')} cm). The transfer (part-, normal- and "
        "lip-side-consistent closest point, Gaussian off the surface, eyelid masks) is compared "
        "with the ICT deltas at the known points. Errors in mm at a 240 mm head height, over "
        "vertices where either moves more than 0.1 mm; relative = sum|err| / sum|truth|; "
        "naive = plain closest-point transfer.", "",
        f"Cases: {len(stats.cases)} ({settings.get('identities')} identities x ops "
        f"{', '.join(settings.get('ops', []))}, ~{settings.get('target_vertices')} vertices).", "",
        "| control | mean mm | p95 mm | max mm | relative | naive relative | truth p95 mm |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for k in order:
        lines.append(f"| {stats.names[k]} | {stats.mean_mm[k]:.3f} | {stats.p95_mm[k]:.2f} | "
                     f"{stats.max_mm[k]:.1f} | {stats.relative[k]:.3f} | "
                     f"{stats.naive_relative[k]:.3f} | {stats.truth_p95_mm[k]:.1f} |")
    rest = np.array([stats.relative[i] for i, n in enumerate(stats.names) if n not in dropped])
    lines += ["", f"**Dropped from stream 2 (transferred targets):** {', '.join(dropped)}.", "",
              f"Why: the highest relative errors of this measurement are {', '.join(measured)}; "
              f"the dropped controls have relative error "
              f"{min(stats.relative[stats.names.index(n)] for n in dropped):.2f}-"
              f"{max(stats.relative[stats.names.index(n)] for n in dropped):.2f} against a median "
              f"of {np.median(rest):.3f} for the others. The eyelids are thin sheets a few mm "
              "apart across the eye opening, so a correspondence a little off the surface lands "
              "on the wrong lid; the motion of these controls is concentrated exactly there. "
              "They keep their supervision in stream 1 (ICT topology) and in the "
              "exactly-carried stream-2 samples (`targets: exact`), and get image supervision "
              "in stage 2.", ""]
    record = {
        "settings": settings, "dropped": list(dropped), "measured_worst": list(measured),
        "controls": {n: {"mean_mm": float(stats.mean_mm[k]), "p95_mm": float(stats.p95_mm[k]),
                         "max_mm": float(stats.max_mm[k]), "relative": float(stats.relative[k]),
                         "naive_relative": float(stats.naive_relative[k]),
                         "truth_p95_mm": float(stats.truth_p95_mm[k])}
                     for k, n in enumerate(stats.names)},
        "cases": stats.cases,
        "summary": {"mean_mm_all": float(stats.mean_mm.mean()),
                    "relative_median": float(np.median(stats.relative)),
                    "dropped": list(dropped), "measured_worst": list(measured)},
    }
    return "\n".join(lines), record


def write_transfer_report(model, out_dir, names: tuple[str, ...], dropped: tuple[str, ...],
                          identities: int = 2, seed: int = 12345,
                          ops: tuple[str, ...] = ("isotropic", "decimate", "decimate_subdiv",
                                                  "mixed"),
                          target_vertices: int = 6000, amplitude: float = 0.05,
                          smooth_iters: int = 2) -> dict:
    """Measure and write ``transfer_error.md`` and ``transfer_error.json`` into ``out_dir``."""
    import json
    from pathlib import Path

    from toporig_cli.core.files import atomic_write_text

    out_dir = Path(out_dir)
    stats = measure_transfer_error(model, names, identities, seed, ops, target_vertices,
                                   amplitude, smooth_iters)
    settings = {"identities": identities, "seed": seed, "ops": list(ops),
                "target_vertices": target_vertices, "amplitude": amplitude,
                "smooth_iters": smooth_iters}
    md, record = transfer_report(stats, dropped, settings)
    for name, text in (("transfer_error.md", md), ("transfer_error.json",
                                                   json.dumps(record, indent=1))):
        atomic_write_text(out_dir / name, text)
    return record
