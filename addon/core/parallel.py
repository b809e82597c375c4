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
#: Takes this long go to threads (shorter ones: starting the threads costs more than they give).
FROM_FRAMES = 20_000


def thread_map(fn: Callable[[T], R], items: Iterable[T], *, frames: int | None = None) -> list[R]:
    """``[fn(x) for x in items]``, on up to :data:`MAX_THREADS` threads unless ``frames`` (the take's
    length) is below :data:`FROM_FRAMES` (results in order; the first exception is raised). ``fn`` must
    only write what no other item reads."""
    items = list(items)
    n = 1 if frames is not None and frames < FROM_FRAMES else min(MAX_THREADS, os.cpu_count() or 1, len(items))
    if n <= 1:
        return [fn(x) for x in items]
    with ThreadPoolExecutor(n, thread_name_prefix="sparsepose") as pool:
        return list(pool.map(fn, items))


class _Ready:
    """A result computed on the calling thread, with the interface of a future."""

    def __init__(self, value):
        self._value = value

    def result(self):
        return self._value


def background(fn: Callable[..., R], *args, frames: int | None = None):
    """Start ``fn(*args)`` on a thread of its own while the caller goes on (e.g. the reference's forward
    kinematics while onnxruntime runs the network); ``.result()`` waits for it and raises what it raised.
    A take shorter than :data:`FROM_FRAMES`, or a single core, runs it here and now."""
    if (frames is not None and frames < FROM_FRAMES) or (os.cpu_count() or 1) < 2:
        return _Ready(fn(*args))
    pool = ThreadPoolExecutor(1, thread_name_prefix="sparsepose")
    try:
        return pool.submit(fn, *args)
    finally:
        pool.shutdown(wait=False)
