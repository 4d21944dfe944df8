"""Independent pieces of work on two threads: numpy, scipy's k-d trees and embree release the
GIL, so the prior's blocks of closest points, per-part matches and per-control smoothing run on
both cores of a small machine (measured on the 2-core box: about 22% off the whole rig)."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from itertools import pairwise
from typing import TypeVar

T = TypeVar("T")
R = TypeVar("R")

WORKERS = 2
"""Threads per call. More did not help on two cores, and a batch with ``--jobs`` already runs a
process per core."""


def each(fn: Callable[[T], R], items: Iterable[T]) -> list[R]:
    """``[fn(x) for x in items]``, in order, on ``WORKERS`` threads (inline for one item)."""
    items = list(items)
    if len(items) <= 1:
        return [fn(x) for x in items]
    with ThreadPoolExecutor(max_workers=WORKERS) as pool:
        return list(pool.map(fn, items))


def blocks(n: int, most: int) -> list[slice]:
    """``n`` items cut into equal blocks of at most ``most``, as many as a multiple of
    ``WORKERS`` when there is more than one: 4,744 queries in blocks of 4,096 would leave one
    thread 648 of them."""
    if n <= 0:
        return []
    count = math.ceil(n / most)
    if count > 1 or n >= 2 * WORKERS:
        count = math.ceil(count / WORKERS) * WORKERS
    bounds = [round(i * n / count) for i in range(count + 1)]
    return [slice(a, b) for a, b in pairwise(bounds) if b > a]
