"""Displacement transfer from an ICT-topology identity onto a new mesh of the same surface
(paper App. A, adapted), semantic corrections, and the transfer's own error.

Dimension letters: N source vertices, T source triangles, M target vertices, K controls,
C candidate triangles per target vertex.

Correspondence: each target vertex takes the closest point on the source surface among
triangles of the same part (eyeballs never take skin motion) whose normal agrees with the target
vertex normal (upper and lower lips or lids never mix), and, in a band around the lip contact
line, of the same lip side (upper/lower lip split from ICT's jawOpen motion). Deltas are
barycentric there. Where the target vertex lies off the source surface (Loop smoothing, decimation
of curved parts) the result blends into Gaussian-weighted interpolation of normal-compatible
source vertices, with a maximum distance. Eye-region controls are then masked to their ICT
support (eyelid masks).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from toporig_cli.controls import ICT_NAMES
from toporig_cli.core.geometry import vertex_normals
from toporig_cli.prior.surface import closest_on_surface

EYE_MASKED: tuple[str, ...] = tuple(n for n in ICT_NAMES if n.startswith("eye"))
"""Controls whose transferred motion is restricted to their ICT support (eyelid masks)."""


@dataclass
class TransferConfig:
    """Lengths are in source units (ICT cm for our identities)."""

    candidates: int = 16
    normal_min: float = 0.35  # cos of the largest normal disagreement allowed (~70 deg)
    normal_penalty: float = 0.1  # an incompatible triangle must be this much closer to win
    on_surface: float = 0.03  # distances below this are pure barycentric
    blend_width: float = 0.05  # fully Gaussian above on_surface + blend_width
    sigma_min: float = 0.15
    neighbours: int = 16
    max_distance: float = 1.5  # farther target vertices get no motion
    lip_band: float = 0.6  # half-height of the lip-side band around the contact line
    eye_mask_radius: float = 1.0
    eye_support: float = 0.005  # fraction of a control's max motion that defines its support


@dataclass
class Correspondence:
    """Attributes: face (M,) int64 source triangle, bary (M, 3) float64, dist (M,) float64,
    gaussian (M,) float64 blend weight of the Gaussian part, compatible (M,) bool (a
    normal-compatible triangle was found)."""

    face: np.ndarray
    bary: np.ndarray
    dist: np.ndarray
    gaussian: np.ndarray
    compatible: np.ndarray


def lip_sides(model_landmarks: np.ndarray, points: np.ndarray, band: float) -> np.ndarray:
    """(P,) int: 1 above / 2 below the lip contact line within ``band``, 0 elsewhere.

    ``model_landmarks`` (68, 3): the identity's Multi-PIE landmarks in the same frame (Y up).
    The line interpolates the inner-lip landmarks 60-67 over x; only the central 80% of the
    mouth width is banded (the corners are left to the normal test).
    """
    upper = model_landmarks[[60, 61, 62, 63, 64]]
    lower = model_landmarks[[60, 67, 66, 65, 64]]
    mid = 0.5 * (upper + lower)
    order = np.argsort(mid[:, 0])
    xs, ys, zs = mid[order, 0], mid[order, 1], mid[order, 2]
    half = 0.5 * (xs[-1] - xs[0])
    cx = 0.5 * (xs[-1] + xs[0])
    x = points[:, 0]
    yl = np.interp(x, xs, ys)
    inside = (np.abs(x - cx) < 0.8 * half) & (np.abs(points[:, 1] - yl) < band) \
        & (points[:, 2] > zs.min() - 3.0)
    side = np.where(points[:, 1] >= yl, 1, 2)
    return np.where(inside, side, 0)


def source_lip_sides(jaw_open: np.ndarray, lower_lip_vertex: int) -> np.ndarray:
    """(N,) int: 2 where ICT's jawOpen moves a vertex more than 35% of the lower lip's motion,
    1 otherwise (upper lip and everything still)."""
    mag = np.linalg.norm(jaw_open, axis=1)
    return np.where(mag > 0.35 * mag[lower_lip_vertex], 2, 1)


def correspond(src_v: np.ndarray, src_f: np.ndarray, src_group: np.ndarray,
               tgt_v: np.ndarray, tgt_f: np.ndarray, *, src_side: np.ndarray | None = None,
               landmarks68: np.ndarray | None = None,
               cfg: TransferConfig = TransferConfig()) -> Correspondence:
    """Part-, normal- and lip-side-consistent closest points of target vertices on the source.

    ``src_group`` (N,) int part group of every source vertex (see ``variants.GROUP_ID``);
    ``src_side`` (N,) lip side (``source_lip_sides``), with ``landmarks68`` (68, 3) of the source.
    """
    from toporig_cli.core.weld import face_components
    from toporig_cli.data.variants import GROUP_ID

    surface = {GROUP_ID["skin"], GROUP_ID["mouth_socket"], GROUP_ID["eye_sockets"]}
    sg = np.where(np.isin(src_group, list(surface)), GROUP_ID["skin"], src_group)
    tri_group = sg[src_f[:, 0]]
    tn = vertex_normals(tgt_v, tgt_f)
    # 1. part label of each target component: majority of its unrestricted closest parts
    f0, _, _, _ = closest_on_surface(src_v, src_f, tgt_v, None, None, k=4)
    comp = face_components(len(tgt_v), tgt_f)
    votes = np.zeros((comp.max() + 1, int(sg.max()) + 1), np.int64)
    np.add.at(votes, (comp, tri_group[f0]), 1)
    tgt_group = votes.argmax(axis=1)[comp]
    # 2. lip side in the band
    tgt_side = np.zeros(len(tgt_v), np.int64)
    tri_side = np.zeros(len(src_f), np.int64)
    if src_side is not None and landmarks68 is not None:
        tgt_side = lip_sides(landmarks68, tgt_v, cfg.lip_band)
        tgt_side[tgt_group != GROUP_ID["skin"]] = 0
        s = src_side[src_f]
        tri_side = np.where((s == 1).all(1), 1, np.where((s == 2).all(1), 2, 0))
    face = np.full(len(tgt_v), -1, np.int64)
    bary = np.zeros((len(tgt_v), 3))
    dist = np.full(len(tgt_v), np.inf)
    compatible = np.zeros(len(tgt_v), bool)
    for g in np.unique(tgt_group):
        for side in (0, 1, 2):
            sel = np.nonzero((tgt_group == g) & (tgt_side == side))[0]
            if len(sel) == 0:
                continue
            allowed = tri_group == g
            if side:
                allowed &= (tri_side == side) | (tri_side == 0)
            if not allowed.any():
                allowed = np.ones(len(src_f), bool)
            fi, bi, di, ci = closest_on_surface(src_v, src_f, tgt_v[sel], tn[sel], allowed,
                                                cfg.candidates, cfg.normal_min,
                                                cfg.normal_penalty)
            face[sel], bary[sel], dist[sel], compatible[sel] = fi, bi, di, ci
    gauss = np.clip((dist - cfg.on_surface) / cfg.blend_width, 0.0, 1.0)
    return Correspondence(face=face, bary=bary, dist=dist, gaussian=gauss, compatible=compatible)


def gaussian_weights(src_v: np.ndarray, src_normals: np.ndarray, tgt_v: np.ndarray,
                     tgt_normals: np.ndarray, dist: np.ndarray,
                     cfg: TransferConfig) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian interpolation weights (App. A) over the nearest source vertices.

    Returns neighbour ids (M, J) and normalised weights (M, J) (rows all zero where no
    normal-compatible source vertex lies within ``max_distance``).
    """
    j = min(cfg.neighbours, len(src_v))
    d, idx = cKDTree(src_v).query(tgt_v, k=j)
    d, idx = d.reshape(len(tgt_v), j), idx.reshape(len(tgt_v), j)
    sigma = np.maximum(dist, cfg.sigma_min)[:, None]
    w = np.exp(-0.5 * (d / sigma) ** 2)
    ok = (np.einsum("mji,mi->mj", src_normals[idx], tgt_normals) >= cfg.normal_min) \
        & (d <= cfg.max_distance)
    w = np.where(ok, w, 0.0)
    s = w.sum(axis=1, keepdims=True)
    return idx, np.where(s > 0, w / np.maximum(s, 1e-300), 0.0)


def eye_masks(src_v: np.ndarray, src_deltas: np.ndarray, names: tuple[str, ...],
              radius: float, support: float = 0.005) -> np.ndarray:
    """(K, N) float mask in [0, 1] on the source vertices: 1 on a control's ICT support
    (|d| > ``support`` x its max), fading to 0 at ``radius`` from it; 1 for controls not in
    ``EYE_MASKED``. Carried to target vertices through the correspondence."""
    out = np.ones((len(names), len(src_v)))
    for k, name in enumerate(names):
        if name not in EYE_MASKED:
            continue
        mag = np.linalg.norm(src_deltas[k], axis=1)
        if mag.max() <= 0:
            out[k] = 0.0
            continue
        inside = mag > support * mag.max()
        d, _ = cKDTree(src_v[inside]).query(src_v, k=1)
        out[k] = 1.0 - np.clip(d / radius, 0.0, 1.0)
    return out


def transfer(src_v: np.ndarray, src_f: np.ndarray, src_deltas: np.ndarray,
             src_group: np.ndarray, tgt_v: np.ndarray, tgt_f: np.ndarray,
             names: tuple[str, ...] = ICT_NAMES, *, src_side: np.ndarray | None = None,
             landmarks68: np.ndarray | None = None,
             cfg: TransferConfig = TransferConfig()) -> tuple[np.ndarray, Correspondence]:
    """Transfer (K, N, 3) source deltas to the target vertices: (K, M, 3) float32."""
    corr = correspond(src_v, src_f, src_group, tgt_v, tgt_f, src_side=src_side,
                      landmarks68=landmarks68, cfg=cfg)
    tri = src_f[corr.face]  # (M, 3)
    out = np.einsum("kmci,mc->kmi", src_deltas[:, tri, :].astype(np.float64), corr.bary)
    blend = corr.gaussian
    if (blend > 0).any():
        sel = np.nonzero(blend > 0)[0]
        idx, w = gaussian_weights(src_v, vertex_normals(src_v, src_f), tgt_v[sel],
                                  vertex_normals(tgt_v, tgt_f)[sel], corr.dist[sel], cfg)
        b = blend[sel][:, None]
        for k in range(len(src_deltas)):  # per control keeps memory at (M, J, 3)
            g = np.einsum("mji,mj->mi", src_deltas[k][idx].astype(np.float64), w)
            out[k, sel] = (1.0 - b) * out[k, sel] + b * g
    far = corr.dist > cfg.max_distance
    out[:, far] = 0.0
    masks = eye_masks(src_v, src_deltas, names, cfg.eye_mask_radius, cfg.eye_support)
    out *= np.einsum("kmc,mc->km", masks[:, tri], corr.bary)[:, :, None]
    return out.astype(np.float32), corr


def barycentric_truth(src_deltas: np.ndarray, src_f: np.ndarray, face: np.ndarray,
                      bary: np.ndarray) -> np.ndarray:
    """(K, M, 3) deltas evaluated exactly at the surface points (face, bary)."""
    return np.einsum("kmci,mc->kmi", src_deltas[:, src_f[face], :].astype(np.float64), bary)


# ---------------------------------------------------------------------------------------------
# The transfer's own error, where the answer is known

def provenance_remesh(src_v: np.ndarray, src_f: np.ndarray, src_group: np.ndarray,
                      separation: np.ndarray, spec) -> tuple[np.ndarray, np.ndarray,
                                                             np.ndarray, np.ndarray]:
    """A remesh of the source whose every vertex has a known source surface point.

    The source is remeshed in a *separated* pose ``src_v + separation`` (N, 3) (mouth open), where
    closest points are unambiguous, and each new vertex is carried back to the neutral through its
    (face, bary). Returns target vertices (M, 3) on the neutral surface, faces (G, 3), and the
    exact source face (M,) and bary (M, 3).
    """
    from toporig_cli.data.remesh import remesh

    posed = src_v + separation
    nv, nf = remesh(posed, src_f, spec)
    corr = correspond(posed, src_f, src_group, nv, nf,
                      cfg=TransferConfig(normal_min=-2.0))  # part-consistent, no normal test
    q0 = np.einsum("mci,mc->mi", src_v[src_f[corr.face]], corr.bary)
    return q0, nf, corr.face, corr.bary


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
