"""``toporig validate FILE``: the Khronos glTF-Validator report, as tables by severity."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from toporig_cli.cli.app import app
from toporig_cli.cli.common import console
from toporig_cli.errors import ExportError, InputError
from toporig_cli.export.validate import (SEVERITIES, ValidatorMissing, count_errors, issue_rows,
                                         validate_gltf)
from toporig_cli.io import load_asset

_STYLE = {"error": "bold red", "warning": "yellow", "info": "cyan", "hint": "dim"}


@app.command("validate")
def validate_cli(
    file: Annotated[Path, typer.Argument(help="A .gltf or .glb file.", dir_okay=False)],
    ignore: Annotated[list[str] | None, typer.Option(
        "--ignore", help="Issue code not to count as an error (repeatable).")] = None,
    max_issues: Annotated[int, typer.Option(help="Stop after this many issues.")] = 1000,
    show: Annotated[str, typer.Option(
        help="Lowest severity to list: error, warning, info or hint.")] = "hint",
    read: Annotated[bool, typer.Option(
        "--read/--no-read", help="Also check that toporig itself can read the file.")] = True,
) -> None:
    """Run the Khronos glTF-Validator on FILE and print its issues by severity.

    Exits non-zero when the file has errors (severity 0) other than --ignore'd codes; warnings,
    infos and hints are listed but do not fail. With --read (the default) the file is also
    loaded by toporig's own reader, and anything it refuses (truncated data, a uri leaving the
    folder, NaN coordinates, ...) is reported as one error line. Needs node and the validator
    package (npm ci --prefix tools/validator).

    Example: toporig validate head_rigged.glb --ignore UNUSED_OBJECT
    """
    levels = {v: k for k, v in SEVERITIES.items()}
    if show not in levels:
        raise typer.BadParameter(f"--show must be one of {', '.join(levels)}")
    if file.suffix.lower() not in (".gltf", ".glb"):
        if read:
            load_asset(file)  # missing file, unknown extension, unreadable mesh: said here
        raise InputError(f"{file}: not a .gltf/.glb file (the glTF-Validator checks glTF only)")
    try:
        report = validate_gltf(file, max_issues=max_issues)
    except ValidatorMissing:
        raise
    except ExportError:
        if read:
            load_asset(file)  # our reader names what is wrong, in one line
        raise
    ignored = tuple(ignore or ())
    rows = [r for r in issue_rows(report) if levels[r[0]] <= levels[show]]
    for sev in ("error", "warning", "info", "hint"):
        group = [r for r in rows if r[0] == sev]
        if not group:
            continue
        table = Table(title=f"{len(group)} {sev}{'s' if len(group) != 1 else ''}",
                      title_style=_STYLE[sev], title_justify="left")
        for col in ("code", "pointer", "message"):
            table.add_column(col, overflow="fold")
        for _, code, pointer, message in group:
            table.add_row(code + (" (ignored)" if code in ignored else ""), pointer, message)
        console.print(table)
    issues = report.get("issues", {})
    errors = count_errors(report, ignored)
    console.print(f"{file}: {errors} errors, {issues.get('numWarnings', 0)} warnings, "
                  f"{issues.get('numInfos', 0)} infos, {issues.get('numHints', 0)} hints "
                  f"(glTF-Validator {report.get('validatorVersion', '?')})", highlight=False,
                  soft_wrap=True)
    if errors:
        if read:
            load_asset(file)  # when our reader also refuses it, its one line is more specific
        first = next(r for r in issue_rows(report) if r[0] == "error" and r[1] not in ignored)
        raise ExportError(f"{file}: {errors} glTF validation error(s), first: {first[1]} at "
                          f"{first[2] or '/'}: {first[3]}")
    if read:
        asset = load_asset(file)
        console.print(f"toporig reads it: {len(asset.primitives)} primitives, "
                      f"{asset.num_vertices:,} vertices, {asset.num_triangles:,} triangles",
                      highlight=False, soft_wrap=True)
