"""Run the Khronos glTF-Validator (npm ``gltf-validator``, by node) on a .gltf/.glb.

The validator is pinned in ``tools/validator/package.json``; install it once with
``npm ci --prefix tools/validator`` (or point ``TOPORIG_GLTF_VALIDATOR`` at a folder holding
``validate.mjs`` and ``node_modules/gltf-validator``). ``validate_gltf`` returns the report
dict exactly as the validator prints it (``issues.numErrors``, ``issues.messages``, ...).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import shutil
import subprocess
from pathlib import Path
from typing import Any

from toporig_cli.errors import ExportError, InputError

log = logging.getLogger(__name__)

SEVERITIES = {0: "error", 1: "warning", 2: "info", 3: "hint"}
VALIDATOR_TIMEOUT_S = 300


class ValidatorMissing(ExportError):
    """node or the gltf-validator package is not installed."""


def validator_dir() -> Path:
    """The folder holding ``validate.mjs``: ``$TOPORIG_GLTF_VALIDATOR``, else the checkout's
    ``tools/validator`` (editable install), else ``./tools/validator``."""
    env = os.environ.get("TOPORIG_GLTF_VALIDATOR")
    if env:
        return Path(env)
    for cand in (Path(__file__).resolve().parents[3] / "tools" / "validator",
                 Path.cwd() / "tools" / "validator"):
        if (cand / "validate.mjs").is_file():
            return cand
    return Path(__file__).resolve().parents[3] / "tools" / "validator"


def find_validator() -> tuple[str, Path]:
    """(node executable, validate.mjs) or ValidatorMissing saying what to install."""
    node = shutil.which("node")
    if node is None:
        raise ValidatorMissing("node is not installed (needed for the Khronos glTF-Validator; "
                               "install Node.js >= 18)")
    folder = validator_dir()
    script = folder / "validate.mjs"
    if not script.is_file():
        raise ValidatorMissing(f"validator script {script} not found (set "
                               "TOPORIG_GLTF_VALIDATOR to the tools/validator folder)")
    if not (folder / "node_modules" / "gltf-validator").is_dir():
        raise ValidatorMissing(f"npm package gltf-validator is not installed in {folder} "
                               f"(run: npm ci --prefix {folder})")
    return node, script


class PendingValidation:
    """A validator started before its file exists: node and the validator (0.4 s) load while
    the file is written, then ``report`` hands it the path. ``cancel`` (or leaving a ``with``
    block without a report) stops it.

    Raises ValidatorMissing when node or the package is missing."""

    def __init__(self, max_issues: int = 1000) -> None:
        node, script = find_validator()
        self.proc = subprocess.Popen([node, str(script), "-", str(max_issues)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)

    def report(self, path: str | os.PathLike) -> dict[str, Any]:
        """The validator's JSON report of ``path``, as a dict (``validate_gltf``)."""
        p = Path(path)
        if not p.is_file():
            self.cancel()
            raise InputError(f"{p}: file not found")
        try:
            out, err = self.proc.communicate(str(p.resolve()) + "\n",
                                             timeout=VALIDATOR_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.cancel()
            raise ExportError(f"{p}: glTF-Validator timed out after {VALIDATOR_TIMEOUT_S} s") \
                from None
        if self.proc.returncode != 0:
            msg = (err.strip().splitlines() or ["no output"])[-1]
            raise ExportError(f"{p}: glTF-Validator failed: {msg}")
        try:
            return json.loads(out)
        except json.JSONDecodeError:
            raise ExportError(f"{p}: glTF-Validator printed no JSON report") from None

    def cancel(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.communicate()

    def __enter__(self) -> "PendingValidation":
        return self

    def __exit__(self, *exc: object) -> None:
        if self.proc.returncode is None:
            self.cancel()


def validate_gltf(path: str | os.PathLike, max_issues: int = 1000) -> dict[str, Any]:
    """Validate one file; the validator's JSON report as a dict.

    Raises:
        InputError: the file does not exist.
        ValidatorMissing: node or the package is missing.
        ExportError: the validator crashed or printed something that is not JSON.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: file not found")
    with PendingValidation(max_issues) as pending:
        return pending.report(p)


def issue_rows(report: dict[str, Any]) -> list[tuple[str, str, str, str]]:
    """(severity, code, pointer, message) per reported issue, most severe first."""
    msgs = report.get("issues", {}).get("messages", []) or []
    rows = sorted(msgs, key=lambda m: (m.get("severity", 3), m.get("code", "")))
    return [(SEVERITIES.get(m.get("severity", 3), "?"), m.get("code", ""),
             m.get("pointer", m.get("offset", "")) and str(m.get("pointer", m.get("offset"))),
             m.get("message", "")) for m in rows]


def count_errors(report: dict[str, Any], ignore: tuple[str, ...] = ()) -> int:
    """Number of severity-0 issues whose code is not in ``ignore``."""
    msgs = report.get("issues", {}).get("messages", []) or []
    if not ignore:
        return int(report.get("issues", {}).get("numErrors", 0))
    return sum(1 for m in msgs if m.get("severity") == 0 and m.get("code") not in ignore)


def error_lines(report: dict[str, Any]) -> list[str]:
    """One ``CODE at POINTER: message`` line per severity-0 issue, in report order."""
    msgs = report.get("issues", {}).get("messages", []) or []
    out = []
    for m in msgs:
        if m.get("severity") == 0:
            where = m.get("pointer", m.get("offset", ""))
            out.append(f"{m.get('code', '?')}{f' at {where}' if where != '' else ''}: "
                       f"{m.get('message', '')}")
    return out


def reject_output(files: list[str | os.PathLike], source: str | os.PathLike | None = None
                  ) -> ExportError | InputError:
    """Our output failed validation: delete every file written, log all the validator's errors
    at debug level (``--verbose``) and return the one-line error to raise, naming the first.
    When the glTF ``source`` fails the validator with every one of those errors too (a material
    value out of range, kept as it was), it is the input's fault (InputError); otherwise a bug
    of ours (ExportError)."""
    first = Path(files[0])
    try:
        lines = error_lines(validate_gltf(first))
    except ExportError as exc:
        lines = [str(exc)]
    for line in lines:
        log.debug("%s: %s", first, line)
    for f in files:
        with contextlib.suppress(OSError):
            Path(f).unlink()
    head = lines[0] if lines else "errors reported"
    head = head if len(head) <= 160 else head[:159] + "…"
    more = f" (+{len(lines) - 1} more, see --verbose)" if len(lines) > 1 else ""
    if lines and _inherited(source, lines):
        return InputError(f"{source}: the input itself fails the glTF validator (output "
                          f"deleted): {head.rstrip('.')}{more}")
    return ExportError(f"{first}: our output fails the glTF validator (deleted): {head}{more}")


def _inherited(source: str | os.PathLike | None, lines: list[str]) -> bool:
    """Whether the glTF/GLB ``source`` fails the validator with every one of ``lines``."""
    if source is None or Path(source).suffix.lower() not in (".gltf", ".glb"):
        return False
    try:
        own = set(error_lines(validate_gltf(source)))
    except ExportError:
        return False
    return set(lines) <= own
