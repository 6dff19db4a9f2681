"""Per-episode scoring and aggregation over episodes with 95 % confidence intervals."""

from __future__ import annotations

import numpy as np

from map_sim.metrics import closed_loop  # noqa: F401  (registers the metrics)
from map_sim.metrics.facts import EpisodeFacts
from map_sim.metrics.registry import METRICS
from map_sim.types import EpisodeLog

Z95 = 1.959963984540054


def score_episode(log: EpisodeLog, facts: EpisodeFacts | None = None) -> dict[str, float]:
    """Every registered metric for one episode, by metric name (``facts``: the log's
    EpisodeFacts, when the caller has already analysed it)."""
    facts = facts or EpisodeFacts(log)
    return {name: float(m.fn(facts)) for name, m in METRICS.items()}


def wilson_interval(successes: float, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (n >= 1)."""
    if n < 1:
        raise ValueError("n must be >= 1")
    p = successes / n
    denom = 1 + z**2 / n
    centre = (p + z**2 / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    lo = 0.0 if successes == 0 else max(0.0, centre - half)  # exact ends, no rounding residue
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return float(lo), float(hi)


BOOTSTRAP_RESAMPLES = 2000


def bootstrap_interval(values: np.ndarray, seed: int = 0) -> tuple[float, float]:
    """Percentile-bootstrap 95 % interval of the mean (deterministic: fixed resampling seed).

    Stays inside the values' range, unlike a t interval on bounded metrics.
    """
    values = np.asarray(values, float)
    if len(values) < 2:
        m = float(values.mean())
        return m, m
    rng = np.random.default_rng(seed)
    means = values[rng.integers(0, len(values), (BOOTSTRAP_RESAMPLES, len(values)))].mean(1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return float(lo), float(hi)


def aggregate(per_episode: list[dict[str, float]]) -> dict[str, dict]:
    """``{aggregate_name: {"mean", "ci95": [lo, hi], "n"}}`` over episodes.

    Rate metrics use the Wilson interval; the rest a percentile bootstrap.
    """
    if not per_episode:
        raise ValueError("no episodes to aggregate")
    out = {}
    for name, metric in METRICS.items():
        values = np.array([ep[name] for ep in per_episode], float)
        if metric.kind == "rate":
            lo, hi = wilson_interval(values.sum(), len(values))
        else:
            lo, hi = bootstrap_interval(values)
        out[metric.aggregate_name] = {"mean": float(values.mean()), "ci95": [lo, hi], "n": len(values)}
    return out
