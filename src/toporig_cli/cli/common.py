"""Shared CLI pieces: consoles, progress bars, output-path checks, logging, worker signals."""

from __future__ import annotations

import logging
import os
import signal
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


def set_verbose(verbose: bool) -> None:
    """``--verbose``: our debug log (validator issues, search details, numpy warnings) on
    stderr; otherwise warnings only, one line each, as they come."""
    logger = logging.getLogger("toporig_cli")
    if verbose and not logger.handlers:
        handler = logging.StreamHandler()
        handler.setFormatter(logging.Formatter("%(message)s"))
        logger.addHandler(handler)
    logger.setLevel(logging.DEBUG if verbose else logging.WARNING)


def _worker_exit(signum: int, frame) -> None:
    from toporig_cli.core.files import remove_unfinished

    remove_unfinished()
    os._exit(128 + signum)


def worker_signals() -> None:
    """In a batch worker process: SIGTERM/SIGINT delete its unfinished outputs and end it at
    once (the parent reports; a worker must not go on to the next job)."""
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, _worker_exit)
