"""Typed errors. Library code raises these; only `cli/app.py` turns them into exit codes."""

import os


class ToporigError(Exception):
    """Base of every error the CLI reports as one clear line."""

    exit_code = 1


class InputError(ToporigError):
    """A file the user gave is missing, unreadable, malformed or hostile."""

    exit_code = 2


class MeshFormatError(InputError):
    """A mesh file is corrupt, truncated or not what its extension says."""


class UnsupportedFeature(InputError):
    """Valid input that uses something this tool does not support."""


class LandmarkError(ToporigError):
    """No face could be found or lifted onto the surface."""

    exit_code = 3


class ExportError(ToporigError):
    """An output could not be written or failed validation."""

    exit_code = 4


class DataError(ToporigError):
    """Training data or ICT FaceKit could not be found or read."""

    exit_code = 5


class WeightsError(ToporigError):
    """Model weights are missing, corrupt or incompatible."""

    exit_code = 6


class Interrupted(BaseException):
    """SIGTERM or SIGINT arrived: unwind (removing partial outputs) and exit 128 + signal.

    A BaseException, so the ``except Exception`` of a batch or a library does not swallow it.
    """

    def __init__(self, signum: int) -> None:
        import signal

        self.signum = signum
        self.exit_code = 128 + signum
        super().__init__(f"interrupted by {signal.Signals(signum).name}")


def batch_error(exc: Exception) -> str:
    """The one line a batch (``rig`` over a folder, ``eval``) records for an item that failed
    before going on to the next: a ``ToporigError``'s message, or "internal error: ..." for a
    bug (with ``TOPORIG_DEBUG`` set a bug re-raises instead, for the traceback)."""
    if isinstance(exc, ToporigError):
        return str(exc)
    if os.environ.get("TOPORIG_DEBUG"):
        raise exc
    return f"internal error: {type(exc).__name__}: {exc}"
