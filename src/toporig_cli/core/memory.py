"""Will a rig fit in memory? Refuse a head too big for this machine with one line, before the
work starts, instead of being killed by the operating system halfway with no message.

A rig holds every control's deltas at full resolution several times over (prior, correction,
eyes, export), so its peak grows with the welded vertex count. Measured (``bench_rig.py`` and
``/usr/bin/time`` on ``toporig rig``): 0.84 GiB at 52k vertices, 1.85 GiB at 211k, 5.33 GiB at
844k (a 1.7M-face scan, 115 s on 2 cores).
"""

from __future__ import annotations

import os

from toporig_cli.errors import InputError

RIG_BASE_BYTES = int(0.7 * 1024**3)
RIG_BYTES_PER_VERTEX = 6 * 1024
"""Peak memory of one rig = base + per welded vertex (a little above every measurement)."""
SKIP_ENV = "TOPORIG_SKIP_MEMORY_CHECK"


def rig_peak_bytes(num_vertices: int) -> int:
    """Estimated peak memory of rigging a head of ``num_vertices`` welded vertices."""
    return RIG_BASE_BYTES + RIG_BYTES_PER_VERTEX * int(num_vertices)


def available_bytes() -> int | None:
    """Memory this process can get without swapping or being killed: the system's
    (``MemAvailable`` on Linux; elsewhere the free physical pages) and, inside a container,
    what its cgroup limit leaves (the smaller); None where neither can be read."""
    found = [b for b in (_system_available(), _cgroup_available()) if b is not None]
    return min(found) if found else None


def _system_available() -> int | None:
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, OSError, ValueError):
        return None


def _cgroup_available() -> int | None:
    """cgroup v2 ``memory.max`` minus ``memory.current`` (None: no limit, or not readable)."""
    try:
        with open("/sys/fs/cgroup/memory.max", encoding="ascii") as fh:
            limit = fh.read().strip()
        if limit == "max":
            return None
        with open("/sys/fs/cgroup/memory.current", encoding="ascii") as fh:
            return max(0, int(limit) - int(fh.read().strip()))
    except (OSError, ValueError):
        return None


def check_rig_memory(num_vertices: int, name: str, available: int | None = None,
                     share: int = 1) -> None:
    """Raise InputError when rigging ``name`` would need more than its ``share``-th of the
    memory available (``available`` bytes; default ``available_bytes()``): ``share`` rigs run
    side by side in a ``--jobs`` batch. ``$TOPORIG_SKIP_MEMORY_CHECK`` set skips the check."""
    if os.environ.get(SKIP_ENV):
        return
    free = available_bytes() if available is None else available
    if free is not None:
        free //= max(1, share)
    need = rig_peak_bytes(num_vertices)
    if free is None or need <= free:
        return
    gib = 1024**3
    raise InputError(f"{name}: {num_vertices:,} vertices need about {need / gib:.1f} GiB to rig, "
                     f"{free / gib:.1f} GiB free: decimate the head or set {SKIP_ENV}=1")
