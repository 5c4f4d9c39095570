"""Shared helpers for the benchmark scripts: timing, device report, JSON output."""

from __future__ import annotations

import json
import os
import platform
import statistics
import time
from collections.abc import Callable
from typing import Any

from jaxpole import files


def median_time(fn: Callable[[], Any], repeats: int = 3) -> float:
    """Median wall time [s] of ``fn()`` over ``repeats`` runs (fn must block)."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def first_and_median_time(
    fn: Callable[[], Any], repeats: int = 3
) -> tuple[float, float]:
    """Wall time [s] of the first ``fn()`` (compile included) and the median of
    ``repeats`` further calls; results are blocked on (``jax.block_until_ready``)."""
    import jax

    start = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - start
    return first, median_time(lambda: jax.block_until_ready(fn()), repeats)


def device_report() -> str:
    import jax

    devs = jax.devices()
    return (
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
        f"jax {jax.__version__} on {len(devs)} x {devs[0].platform} device(s)"
    )


def entry(name, value, unit, baseline, baseline_value) -> dict:
    """One benchmark figure; ``ratio`` = value / baseline_value (higher is better)."""
    return {
        "name": name,
        "value": value,
        "unit": unit,
        "baseline": baseline,
        "baseline_value": baseline_value,
        "ratio": value / baseline_value if baseline_value else None,
    }


def write_json(path: str | None, entries: list[dict]) -> None:
    """Write ``entries`` to ``path``, replacing same-named entries already there."""
    if not path:
        return
    existing = []
    if os.path.exists(path):
        with open(path) as f:
            existing = json.load(f)
    names = {e["name"] for e in entries}
    merged = [e for e in existing if e.get("name") not in names] + entries
    files.write_json(path, merged)
