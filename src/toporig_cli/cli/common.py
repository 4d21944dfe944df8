"""Shared CLI pieces: consoles, progress bars, output-path checks."""

from __future__ import annotations

from pathlib import Path

from rich.console import Console
from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                           TimeElapsedColumn, TimeRemainingColumn)

from toporig_cli.errors import InputError

console = Console()
console_err = Console(stderr=True)


def progress(transient: bool = False) -> Progress:
    """The one progress-bar style every long command uses (stderr, so stdout stays clean)."""
    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TimeElapsedColumn(), TimeRemainingColumn(), TextColumn("{task.fields[info]}"),
                    console=console_err, transient=transient)


def check_output(output: Path, force: bool, inputs: tuple[Path, ...] = ()) -> None:
    """Refuse to overwrite an input, or an existing output without ``--force``."""
    resolved = output.resolve()
    for src in inputs:
        if src.exists() and src.resolve() == resolved:
            raise InputError(f"{output}: refusing to overwrite the input file")
    if output.exists() and not force:
        raise InputError(f"{output} exists (use --force to overwrite)")
    if output.exists() and output.is_dir():
        raise InputError(f"{output} is a directory")
