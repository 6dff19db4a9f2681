"""Shared by the benchmarks that time a change against its reference on the same inputs."""

from __future__ import annotations

import time
from typing import Callable, Iterable


def interleaved_totals(variants: dict[str, Callable[[], Callable[[], object]]], repeats: int) -> dict[str, float]:
    """Seconds each variant took over ``repeats`` rounds, the variants taking turns within a
    round so that a drift of the machine's speed hits them alike. A variant is a callable that
    prepares its inputs (untimed) and returns the timed work."""
    totals = dict.fromkeys(variants, 0.0)
    for _ in range(repeats):
        for name, prepare in variants.items():
            work = prepare()
            t = time.perf_counter()
            work()
            totals[name] += time.perf_counter() - t
    return totals


def print_speedup(totals: dict[str, float], calls: int, summary: str) -> None:
    """Each variant's ms per call, then ``summary`` with the first (the reference) over the last."""
    width = max(map(len, totals))
    for name, total in totals.items():
        print(f"{name:{width}s} {total / calls * 1e3:7.3f} ms per call")
    values = list(totals.values())
    print(f"{summary}; speed-up {values[0] / values[-1]:.1f}x")


def each(function: Callable, inputs: Iterable[tuple]) -> Callable[[], None]:
    """The work of calling ``function`` on every argument tuple of ``inputs``."""
    return lambda: [function(*args) for args in inputs]
