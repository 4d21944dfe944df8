"""One head file end to end: load -> ``rig.pipeline.rig_asset`` -> glTF/GLB
(``export.gltf``) -> the Khronos validator (-> a contact sheet), every stage timed; what the
CLI's ``rig`` runs per file.
"""

from __future__ import annotations

import time
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from toporig_cli.core.asset import Asset
from toporig_cli.rig.pipeline import RigOptions, rig_asset
from toporig_cli.rig.targets import RigResult

if TYPE_CHECKING:
    from toporig_cli.model.bundled import PriorOnly
    from toporig_cli.model.network import TopoRigNet


def write_rig(asset: Asset, result: RigResult, out: Path, validate: bool = True) -> dict:
    """Write the rig as glTF/GLB (``export.gltf.write_gltf``), then run the Khronos validator
    when it is installed (started before the file is written, so node's start is hidden behind
    the writing). Returns {"files": [...], "validator": {...} or None}; timings go to
    ``result.timings["export"]`` / ``["validate"]``."""
    from toporig_cli.export.gltf import write_gltf
    from toporig_cli.export.validate import PendingValidation, ValidatorMissing, count_errors

    pending = None
    if validate:
        try:
            pending = PendingValidation()  # node loads while the file is written
        except ValidatorMissing:
            pass
    with pending if pending is not None else nullcontext():
        t0, c0 = time.perf_counter(), time.process_time()
        mesh = result.welded
        targets = mesh.scatter(result.deltas)
        files = write_gltf(asset, targets, list(result.names), out,
                           extra_primitives=result.extras, welded=mesh)
        result.timings["export"] = time.perf_counter() - t0
        result.info.setdefault("cpu_s", {})["export"] = round(time.process_time() - c0, 3)
        report = None
        if validate:
            t0 = time.perf_counter()
            if pending is not None:
                rep = pending.report(files[0])
                report = {"errors": count_errors(rep),
                          "warnings": int(rep.get("issues", {}).get("numWarnings", 0))}
            result.timings["validate"] = time.perf_counter() - t0
    return {"files": [str(f) for f in files], "validator": report}


@dataclass
class RigRun:
    """One ``rig_file`` run: outputs, counts, timings (for the CLI's summary table)."""

    input: Path
    output: Path
    targets: int = 0
    vertices: int = 0
    faces: int = 0
    timings: dict[str, float] = field(default_factory=dict)
    validator: dict | None = None
    info: dict = field(default_factory=dict)
    files: list[str] = field(default_factory=list)
    preview: Path | None = None


def rig_file(path: Path, out: Path, net: TopoRigNet | PriorOnly, options: RigOptions | None = None, *,
             meta: dict | None = None, preview: Path | None = None, heatmap: bool = False,
             validate: bool = True) -> RigRun:
    """load -> ``rig_asset`` -> ``write_rig`` (-> contact sheet), all timed."""
    from toporig_cli.io import load_asset

    start = time.perf_counter()
    asset = load_asset(path)
    t_load = time.perf_counter() - start
    result = rig_asset(asset, net, options, meta=meta)
    mesh, lm = result.welded, result.landmarks
    written = write_rig(asset, result, out, validate=validate)
    timings = {"load": t_load, **result.timings}
    if preview is not None:
        from toporig_cli.core.files import atomic_write_bytes
        from toporig_cli.landmarks.pipeline import asset_shading, encode_png
        from toporig_cli.rig.preview import rig_contact_sheet

        t0 = time.perf_counter()
        sheet = rig_contact_sheet(mesh, result, lm, shading=asset_shading(asset, mesh),
                                  heatmap=heatmap, title=Path(path).name)
        atomic_write_bytes(preview, encode_png(sheet))
        timings["preview"] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - start
    return RigRun(input=Path(path), output=Path(out), targets=result.num_targets,
                  vertices=asset.num_vertices, faces=asset.num_triangles, timings=timings,
                  validator=written["validator"], info=result.info, files=written["files"],
                  preview=preview)
