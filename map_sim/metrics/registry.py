"""Metric registry: named pure functions over an episode, with how they aggregate.

Refuses duplicate registrations and unknown names, so a typo never silently yields nothing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from map_sim.registry import unknown_name_error

METRIC_VERSION = "1"
KINDS = ("rate", "mean")


@dataclass(frozen=True)
class Metric:
    """``fn`` maps EpisodeFacts to a float; ``kind`` "rate" metrics are 0/1 per episode and
    aggregate to ``aggregate_name`` (name + "_rate") with a Wilson interval. ``timing``
    metrics measure wall time, so they differ between two runs of the same episode."""

    name: str
    fn: Callable
    kind: str
    description: str
    timing: bool = False

    @property
    def aggregate_name(self) -> str:
        return f"{self.name}_rate" if self.kind == "rate" else self.name


METRICS: dict[str, Metric] = {}


def register(name: str, kind: str, description: str, timing: bool = False) -> Callable[[Callable], Callable]:
    """Decorator: register ``fn`` under ``name``."""
    if kind not in KINDS:
        raise ValueError(f"metric {name!r}: kind must be one of {KINDS}, got {kind!r}")

    def wrap(fn: Callable) -> Callable:
        if name in METRICS:
            raise ValueError(f"metric {name!r} is already registered")
        METRICS[name] = Metric(name, fn, kind, description, timing)
        return fn

    return wrap


def get_metric(name: str) -> Metric:
    if name not in METRICS:
        raise unknown_name_error("metric", name, sorted(METRICS))
    return METRICS[name]
