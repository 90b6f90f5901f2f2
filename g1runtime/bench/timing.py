"""Small timing helpers shared by the benchmarks."""

from __future__ import annotations

import json
import time
from collections.abc import Callable

import numpy as np


def per_call_us(fn: Callable[[], object], *, calls: int = 2000, batches: int = 15) -> dict[str, float]:
    """Per-call cost in µs: median and best of `batches` batch means (robust to VM stalls)."""
    fn()
    means = []
    for _ in range(batches):
        t0 = time.perf_counter_ns()
        for _ in range(calls):
            fn()
        means.append((time.perf_counter_ns() - t0) / calls / 1e3)
    return {"median": float(np.median(means)), "best": float(np.min(means))}


def single_calls_ns(fn: Callable[[], object], n: int) -> np.ndarray:
    """(n,) int64 ns of `fn()` timed one call at a time (includes ~0.1 µs of timer overhead): the
    jitter, not the mean."""
    samples = np.empty(n, dtype=np.int64)
    for k in range(n):
        t0 = time.perf_counter_ns()
        fn()
        samples[k] = time.perf_counter_ns() - t0
    return samples


def time_repeats(restore: Callable[[], None], body: Callable[[], None], repeats: int) -> np.ndarray:
    """Wall seconds of `body()` over `repeats` runs, calling `restore()` (untimed) before each."""
    walls = []
    for _ in range(repeats):
        restore()
        t0 = time.perf_counter()
        body()
        walls.append(time.perf_counter() - t0)
    return np.array(walls)


def percentiles_us(samples_ns: np.ndarray | list[int]) -> dict[str, float]:
    """p50/p99/max of durations given in ns, in µs."""
    arr = np.asarray(samples_ns, dtype=np.float64) / 1e3
    if arr.size == 0:
        return {"p50": float("nan"), "p99": float("nan"), "max": float("nan"), "n": 0}
    return {
        "p50": float(np.percentile(arr, 50)),
        "p99": float(np.percentile(arr, 99)),
        "max": float(arr.max()),
        "n": int(arr.size),
    }


def print_and_save(text: str, results: dict, json_path: str | None) -> int:
    """Print a benchmark's report and, if asked, write its numbers as JSON; returns exit status 0."""
    print(text)
    if json_path:
        with open(json_path, "w") as f:
            json.dump(results, f, indent=2)
    return 0
