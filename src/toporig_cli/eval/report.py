"""Paper-style result tables (rich, markdown, JSON), a per-control CSV and Fig. 3-style error maps.

Files written by ``write_report(run, out)``::

    OUT/results.json      settings, protocol text, the summary (``protocol.summary``)
    OUT/results.md        the table as markdown, with the protocol definition
    OUT/per_control.csv   one row per method x stream x control, both masks, zero beside
    OUT/maps/<sample>.png error maps: rows = controls, columns = reference |d| then each
                          method's per-vertex error, all on one 0-15 mm colour scale
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import numpy as np

from toporig_cli.core.files import atomic_write_bytes, atomic_write_text
from toporig_cli.eval.protocol import MAP_SCALE_MM, MASK_KEYS, STREAMS, ErrorMap, EvalRun, summary

PROTOCOL_TEXT = (
    "Errors on displacement fields. Each neutral is standardized to a 240 mm head height, where "
    "height = the neutral's extent along its up axis, whatever parts the mesh includes (neck, "
    "eyes, inner mouth if present). Only vertices whose reference displacement exceeds 0.01 mm "
    "count (second mask: > 1 mm, the moving region). MAE is coordinate-wise (mean |error| over "
    "x, y, z of the masked vertices), Q95 is the 95th percentile of per-vertex Euclidean error; "
    "both are averaged with equal weight over identity-control pairs (controls supervised in "
    "the sample only). 'x zero' = the method's value divided by zero displacement's on the same "
    "pairs. 'folded/torn' = share of the method's targets that fold (more than 0.5% of the "
    "faces that move turn their normal past 90 deg) or tear (an edge of a moving face stretches "
    "past 3x). Seconds per head: prediction only (landmarks from the data set; model and ICT "
    "loading excluded).")


def _f(x: float, digits: int = 3) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


HEADER = ("method", "stream", "MAE mm", "Q95 mm", "MAE x zero", "Q95 x zero",
          "MAE >1mm", "Q95 >1mm", "MAE x zero >1mm", "Q95 x zero >1mm", "folded/torn", "pairs",
          "s/head")


def table_rows(summ: dict) -> list[tuple[str, ...]]:
    """One row per method x stream (ict, transfer, all), as strings, in ``HEADER`` order."""
    rows = []
    for stream in STREAMS:
        for m, res in summ["methods"].items():
            a, b = res[stream][MASK_KEYS[0]], res[stream][MASK_KEYS[1]]
            if not a["pairs"]:
                continue
            rows.append((m, stream, _f(a["mae_mm"]), _f(a["q95_mm"]), _f(a["mae_frac"], 2),
                         _f(a["q95_frac"], 2), _f(b["mae_mm"]), _f(b["q95_mm"]),
                         _f(b["mae_frac"], 2), _f(b["q95_frac"], 2),
                         _f(res[stream].get("torn_share", float("nan")), 3), str(a["pairs"]),
                         _f(summ["seconds_per_head"].get(m, {}).get(stream), 2)))
    return rows


SHORT_HEADER = ("method", "stream", "MAE", "Q95", "MAE/0", "Q95/0", "MAE>1", "Q95>1",
                "MAE/0>1", "Q95/0>1", "torn", "pairs", "s/head")


def rich_table(summ: dict, title: str = "TopoRig evaluation (240 mm heads)"):
    """The table as a ``rich.table.Table`` (short headers; mm; /0 = fraction of zero's;
    >1 = moving-region mask)."""
    from rich.table import Table

    t = Table(title=title, show_lines=False, padding=(0, 1),
              caption="mm at 240 mm head height; /0 = fraction of zero displacement's; "
                      ">1 = reference displacement > 1 mm; torn = share of targets that fold "
                      "(> 0.5% of moving faces flip) or tear (an edge stretches past 3x)")
    for i, h in enumerate(SHORT_HEADER):
        t.add_column(h, justify="left" if i < 2 else "right", no_wrap=True)
    last = None
    for row in table_rows(summ):
        if last is not None and row[1] != last:
            t.add_section()
        last = row[1]
        t.add_row(*row)
    return t


def markdown_table(summ: dict, settings: dict) -> str:
    """The table as markdown, preceded by the settings and the protocol definition."""
    lines = [f"# TopoRig evaluation: split `{settings.get('split')}`", "",
             f"Data: `{settings.get('data')}`; identities {settings.get('identities')} "
             f"({settings.get('samples')} samples); weights: `{settings.get('weights')}`.", "",
             f"Protocol: {PROTOCOL_TEXT}", "",
             "| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
    lines += ["| " + " | ".join(r) + " |" for r in table_rows(summ)]
    if summ.get("failures"):
        lines += ["", "Failures:"] + [f"- {f['method']} on {f['sample']}: {f['error']}"
                                      for f in summ["failures"]]
    return "\n".join(lines) + "\n"


def per_control_csv(summ: dict) -> str:
    """The per-control rows of ``summary`` as CSV text."""
    rows = summ["per_control"]
    if not rows:
        return ""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0].keys()), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{v:.5f}" if isinstance(v, float) else v) for k, v in r.items()})
    return buf.getvalue()


def _label(img: np.ndarray, text: str) -> np.ndarray:
    from PIL import Image, ImageDraw

    im = Image.fromarray(img)
    ImageDraw.Draw(im).text((4, 3), text, fill=(255, 255, 255))
    return np.asarray(im)


def colour_bar(width: int, height: int = 22, vmax: float = MAP_SCALE_MM) -> np.ndarray:
    """(height, width, 3) uint8 legend of the shared error scale, 0 .. vmax mm."""
    from toporig_cli.landmarks.render import render_heatmap_colors

    ramp = render_heatmap_colors(np.linspace(0, vmax, width), vmax)
    bar = np.repeat(ramp[None], height, axis=0)
    return _label(bar, f"0 mm {'':>6} shared scale {'':>6} {vmax:g} mm")


def sample_map_image(maps: list[ErrorMap], size: int = 256,
                     vmax: float = MAP_SCALE_MM) -> np.ndarray:
    """(H, W, 3) uint8 grid for one sample: a row per control, columns reference |d| then each
    method's per-vertex error, frontal view, one shared 0-``vmax`` mm scale."""
    from toporig_cli.landmarks.camera import frame_mesh
    from toporig_cli.landmarks.render import RayTarget, render, render_heatmap_colors

    first = maps[0]
    target = RayTarget(first.vertices, first.faces)
    if first.focus is not None:
        centre = first.focus.mean(0)
        radius = np.linalg.norm(first.focus - centre, axis=1).max()
        near = np.linalg.norm(first.vertices - centre, axis=1) < 1.3 * radius
        focus = first.vertices[near] if near.sum() >= 4 else None
    else:
        focus = None
    cam = frame_mesh(first.vertices, first.up, first.forward, width=size, height=size,
                     focus=focus)
    rows = []
    for em in maps:
        tiles = [("reference |d|", em.ref_mm)] + list(em.errors.items())
        row = []
        for name, values in tiles:
            img = render(None, None, cam, target=target,
                         vertex_colors=render_heatmap_colors(values, vmax)).rgb
            row.append(_label(img, f"{em.control}: {name}"))
        rows.append(np.concatenate(row, axis=1))
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0))) for r in rows]
    grid = np.concatenate(rows + [colour_bar(width, vmax=vmax)], axis=0)
    return grid


def write_error_maps(maps: list[ErrorMap], out: Path, size: int = 256) -> list[Path]:
    """One PNG per sample under ``out``; returns the paths."""
    from toporig_cli.landmarks.pipeline import encode_png

    out.mkdir(parents=True, exist_ok=True)
    by_sample: dict[str, list[ErrorMap]] = {}
    for em in maps:
        by_sample.setdefault(em.sample, []).append(em)
    paths = []
    for sample, group in by_sample.items():
        path = out / f"{sample}.png"
        atomic_write_bytes(path, encode_png(sample_map_image(group, size)))
        paths.append(path)
    return paths


def jsonable(x):
    """``x`` with NaN/inf as None and numpy scalars as Python numbers (strict JSON)."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        return jsonable(x.item())
    return x


def write_report(run: EvalRun, out: Path, maps: bool = True) -> tuple[dict, list[Path]]:
    """Write results.json/.md, per_control.csv and (optionally) maps/*.png under ``out``.

    Returns (summary, written paths). NaN is written as JSON null.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summ = summary(run)
    doc = {"format": "toporig-eval/1", "settings": run.settings, "protocol": PROTOCOL_TEXT,
           **summ}
    paths = [out / "results.json", out / "results.md", out / "per_control.csv"]
    atomic_write_text(paths[0], json.dumps(jsonable(doc), indent=2))
    atomic_write_text(paths[1], markdown_table(summ, run.settings))
    atomic_write_text(paths[2], per_control_csv(summ))
    if maps and run.maps:
        paths += write_error_maps(run.maps, out / "maps")
    return summ, paths
