"""The root Typer app. The only place that turns library errors into messages and exit codes."""

from __future__ import annotations

import importlib
import logging
import os
import signal
import sys
import warnings

import typer
from rich.markup import escape

from toporig_cli import __version__
from toporig_cli.cli.common import console_err
from toporig_cli.errors import Interrupted, ToporigError

log = logging.getLogger("toporig_cli")

app = typer.Typer(
    name="toporig",
    help="Facial auto-rigging for any head: 45 learned FACS blendshapes, rigid gaze and an "
    "inner mouth, written as glTF morph targets. Topology, UVs and materials are untouched.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
    rich_markup_mode="markdown",
)


def _command_modules() -> list[str]:
    """Every module of ``toporig_cli.cli`` but this one and ``common`` holds commands; each
    registers them on ``app`` when imported."""
    import pkgutil

    from toporig_cli import cli

    return sorted(m.name for m in pkgutil.iter_modules(cli.__path__)
                  if m.name not in ("app", "common"))


def _version(value: bool) -> None:
    if value:
        typer.echo(f"toporig {__version__}")
        raise typer.Exit()


@app.callback()
def root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                 help="Print the version and exit."),
) -> None:
    """TopoRig CLI."""


for _module in _command_modules():
    importlib.import_module(f"toporig_cli.cli.{_module}")


def _raise_interrupted(signum: int, frame) -> None:
    """First SIGTERM/SIGINT: unwind through every ``finally`` (temp files go); later ones are
    ignored so the unwinding itself is not cut short."""
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, signal.SIG_IGN)
    raise Interrupted(signum)


def _log_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Python/numpy warnings go to the debug log (``--verbose``), never bare to stderr."""
    log.debug("%s: %s (%s:%s)", category.__name__, message, filename, lineno)


def main() -> None:
    """Console-script entry point: run the app, turning our errors into one line and a code."""
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGTERM, signal.SIGINT)}
    shown = warnings.showwarning
    try:
        for sig in handlers:
            signal.signal(sig, _raise_interrupted)
        warnings.showwarning = _log_warning
        try:
            _run()
        except Interrupted as exc:  # the signal came while an error line was being printed
            _interrupted(exc.signum)
    finally:
        warnings.showwarning = shown
        for sig, handler in handlers.items():
            signal.signal(sig, handler)


def _interrupted(signum: int) -> None:
    from toporig_cli.core.files import remove_unfinished

    remove_unfinished()
    name = signal.Signals(signum).name
    console_err.print(f"[bold red]error:[/] interrupted by {name}; unfinished outputs removed",
                      highlight=False, soft_wrap=True)
    sys.exit(128 + signum)


def _run() -> None:
    try:
        code = app(standalone_mode=False)  # a command's typer.Exit(code) comes back here
    except ToporigError as exc:
        console_err.print(f"[bold red]error:[/] {escape(str(exc))}", highlight=False,
                          soft_wrap=True)
        sys.exit(exc.exit_code)
    except Interrupted as exc:
        _interrupted(exc.signum)
    except KeyboardInterrupt:  # a SIGINT that came before our handler was in place
        _interrupted(signal.SIGINT)
    except BrokenPipeError:
        sys.exit(130)
    except SystemExit:
        raise
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except typer.Abort:
        sys.exit(1)
    except Exception as exc:  # noqa: BLE001 - the last line of defence against tracebacks
        show = getattr(exc, "show", None)  # usage errors of Typer's bundled click
        if callable(show) and hasattr(exc, "exit_code"):
            show()
            sys.exit(exc.exit_code)
        if os.environ.get("TOPORIG_DEBUG"):
            raise
        console_err.print(f"[bold red]internal error:[/] {type(exc).__name__}: {escape(str(exc))} "
                          "(set TOPORIG_DEBUG=1 for a traceback)", highlight=False, soft_wrap=True)
        sys.exit(70)
    sys.exit(code if isinstance(code, int) else 0)
