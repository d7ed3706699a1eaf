"""One way to time a call and to summarise the times: every latency the project prints comes from here.

``summary_ms`` is the one formula (numpy's linear percentiles) for the median, p90, p95, mean, min and
max of a list of milliseconds; ``time_repeated`` times one call after a warm-up; ``lap`` times a block
into a list, for loops whose every pass has other inputs.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator, Sequence

import numpy as np


def summary_ms(times_ms: Sequence[float]) -> dict:
    """median_ms, p90_ms, p95_ms, mean_ms, min_ms, max_ms and n of ``times_ms`` (at least one value)."""
    values = np.asarray(times_ms, dtype=np.float64)
    if values.ndim != 1 or len(values) == 0:
        raise ValueError(f"need at least one time, got {values.shape}")
    return {"median_ms": float(np.median(values)), "p90_ms": float(np.percentile(values, 90)),
            "p95_ms": float(np.percentile(values, 95)), "mean_ms": float(values.mean()),
            "min_ms": float(values.min()), "max_ms": float(values.max()), "n": int(len(values))}


@contextlib.contextmanager
def lap(times_ms: list[float], per: float = 1.0, synchronize: Callable[[], None] | None = None,
        clock: Callable[[], float] | None = None) -> Iterator[None]:
    """Append the block's milliseconds (divided by ``per``) to ``times_ms``: wall-clock time, or ``clock``'s
    (``time.thread_time`` for the calling thread's CPU time); ``synchronize`` (``torch.cuda.synchronize``)
    is called before the clock starts and before it stops."""
    now = clock or time.perf_counter
    if synchronize is not None:
        synchronize()
    began = now()
    yield
    if synchronize is not None:
        synchronize()
    times_ms.append(1000.0 * (now() - began) / per)


def time_repeated(function: Callable[[], object], repeats: int, warmup: int = 0, per: float = 1.0,
                  synchronize: Callable[[], None] | None = None,
                  clock: Callable[[], float] | None = None) -> list[float]:
    """``function()`` run ``warmup`` times untimed, then ``repeats`` times, each timed (ms / ``per``, by
    ``clock`` as in ``lap``)."""
    if repeats < 1 or warmup < 0:
        raise ValueError(f"need repeats >= 1 and warmup >= 0, got {repeats} and {warmup}")
    for _ in range(warmup):
        function()
    times: list[float] = []
    for _ in range(repeats):
        with lap(times, per, synchronize, clock):
            function()
    return times
