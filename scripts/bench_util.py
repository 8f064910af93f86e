"""Shared helpers of the benchmark scripts."""

import time

import numpy as np


def median_time_s(fn, repeats):
    """Median wall time of ``repeats`` calls of ``fn()``, seconds."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))
