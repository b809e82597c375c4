"""Independent array work on the machine's cores: numpy's loops and onnxruntime run outside the GIL, so a
few threads over separate slices of a big take use more than one core (a one-hour file: the BVH parse
and the retarget's per-segment products). Small inputs stay on the calling thread."""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from typing import Callable, Iterable, TypeVar

T = TypeVar("T")
R = TypeVar("R")

#: Threads at most (fewer on fewer cores): the work between numpy's calls holds the GIL, so more gain little.
MAX_THREADS = 4


def thread_map(fn: Callable[[T], R], items: Iterable[T], *, parallel: bool = True) -> list[R]:
    """``[fn(x) for x in items]``, on up to :data:`MAX_THREADS` threads when ``parallel`` (results in order;
    the first exception is raised). ``fn`` must only write what no other item reads."""
    items = list(items)
    n = min(MAX_THREADS, os.cpu_count() or 1, len(items)) if parallel else 1
    if n <= 1:
        return [fn(x) for x in items]
    with ThreadPoolExecutor(n, thread_name_prefix="sparsepose") as pool:
        return list(pool.map(fn, items))
