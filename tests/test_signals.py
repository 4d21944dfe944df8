"""SIGTERM/SIGINT on the real ``toporig rig``: sent at the moment it writes, they leave no temp
file and no partial output, and exit 128 + signal with one line. In a ``--jobs 2`` batch the
workers stop too and every finished output stays, valid and readable by others (0644)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
HEAD = REPO / "examples" / "head.glb"
CHEAP = ("--no-mouth", "--no-gaze", "--controls", "jawOpen")


def _rig(*args: str) -> subprocess.Popen:
    """The real command, from the checkout (where it finds the validator), umask 022."""
    return subprocess.Popen([sys.executable, "-m", "toporig_cli", "rig", *args], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: os.umask(0o022))


def _watch(proc: subprocess.Popen, folder: Path, outputs: bool = True,
           timeout: float = 120) -> str | None:
    """Spin until a temp file appears in ``folder`` (or, with ``outputs``, if the write was
    too quick to see, the output itself): "tmp", "output", or None at the timeout or when the
    run ends first."""
    end = time.monotonic() + timeout
    while time.monotonic() < end and proc.poll() is None:
        names = os.listdir(folder)
        if any(n.endswith(".tmp") for n in names):
            return "tmp"
        if outputs and any(n.endswith((".glb", ".png")) for n in names if n[0] != "."):
            return "output"
    return None


def _children(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(entry.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _validator_errors(path: Path) -> int:
    from toporig_cli.export.validate import ValidatorMissing, validate_gltf

    try:
        return int(validate_gltf(path)["issues"]["numErrors"])
    except ValidatorMissing as exc:
        pytest.skip(str(exc))


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_while_writing_leaves_nothing(tmp_path, sig):
    out = tmp_path / "out"
    out.mkdir()
    proc = _rig(str(HEAD), "-o", str(out / "rigged.glb"), "--preview", str(out / "sheet.png"),
                *CHEAP)
    seen = _watch(proc, out)
    proc.send_signal(sig)
    print(f"{sig.name} sent when the {seen} appeared")
    _, err = proc.communicate(timeout=60)
    assert seen in ("tmp", "output"), f"the run ended before it was signalled: {err}"
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert proc.returncode == 128 + sig, err
    assert len(lines) == 1 and f"interrupted by {sig.name}" in lines[0], err
    assert os.listdir(out) == [], f"left behind after a {sig.name} seen at {seen}"


def test_sigterm_batch_jobs_2_keeps_finished_outputs(tmp_path):
    heads, out = tmp_path / "heads", tmp_path / "out"
    heads.mkdir()
    for name in "abcdefgh":  # enough that a loaded machine cannot finish them all first
        shutil.copy(HEAD, heads / f"{name}.glb")
    proc = _rig(str(heads), "--out-dir", str(out), "--jobs", "2", *CHEAP)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True)
    reader.start()
    while not any(ln.startswith("ok ") for ln in lines) and proc.poll() is None:
        time.sleep(0.05)
    workers = _children(proc.pid)
    seen = _watch(proc, out, outputs=False, timeout=20) or "after the first finished head"
    print(f"SIGTERM sent at {seen}")
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=60)
    reader.join(10)
    assert proc.returncode == 143, f"signalled at {seen}: {''.join(lines)}"
    assert "interrupted by SIGTERM" in lines[-1] and "Traceback" not in "".join(lines)
    finished = [ln.split(" -> ")[1].split(" (")[0] for ln in lines if ln.startswith("ok ")]
    assert finished
    kept = sorted(out.iterdir())
    assert not [p for p in kept if p.name.startswith(".") or p.suffix == ".tmp"], kept
    assert {str(p) for p in kept} >= set(finished) and len(kept) < 8
    for p in kept:  # finished before the signal: intact, valid, readable by others
        assert p.stat().st_mode & 0o777 == 0o644
        assert _validator_errors(p) == 0
    end = time.monotonic() + 15
    while any(_alive(w) for w in workers) and time.monotonic() < end:
        time.sleep(0.1)
    assert workers and not any(_alive(w) for w in workers), "workers outlived the batch"
