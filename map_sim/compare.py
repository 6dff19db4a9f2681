"""Two runs of the same episodes compared episode by episode.

Two heads (or one head under two configs) driven on the same seeds of the same scenario meet
the same maps, routes and traffic, so the fair question is paired: on how many episodes did
only one of them succeed? Intervals of two rates overlap long after a paired test separates
them. Rate metrics (0/1 per episode) get the exact McNemar test (a two-sided binomial test on
the discordant episodes); the others the paired mean difference with its 95 % t interval.
Timing metrics are left out: they measure the machine, not the planner.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from map_sim.metrics.aggregate import METRICS  # importing aggregate registers every metric
from map_sim.results import config_differences, read_episodes, read_run_file


@dataclass(frozen=True)
class RateComparison:
    """A 0/1 metric over the paired episodes: how many episodes score 1 in ``a`` and in
    ``b``, how many only in one of them, and the exact McNemar two-sided p of that split."""

    name: str
    a: int
    b: int
    only_a: int
    only_b: int
    p: float


@dataclass(frozen=True)
class MeanComparison:
    """A per-episode metric's means over the paired episodes, the mean of b − a with its
    95 % t interval, and the paired t test's two-sided p (1 where every difference is 0)."""

    name: str
    mean_a: float
    mean_b: float
    diff: float
    ci95: tuple[float, float]
    p: float


@dataclass(frozen=True)
class RunComparison:
    """``a`` and ``b`` (each run's policy label, ``name@checkpoint`` for one given by file), the seeds both ran (``paired``) and those only
    one did, what differs in their run configs (key, a's value, b's value), each metric
    compared, and each run's terminations over the paired episodes."""

    a: str
    b: str
    scenario: str
    paired: tuple[int, ...]
    only_in_a: tuple[int, ...]
    only_in_b: tuple[int, ...]
    config_diff: tuple[tuple[str, object, object], ...]
    rates: tuple[RateComparison, ...]
    means: tuple[MeanComparison, ...]
    terminations: dict[str, tuple[int, int]]


def mcnemar_p(only_a: int, only_b: int) -> float:
    """Exact two-sided McNemar p: the chance, were both runs equally likely to be the one that
    scores on a discordant episode, of a split at least this uneven (1 with none)."""
    from scipy.stats import binomtest

    n = only_a + only_b
    return 1.0 if n == 0 else float(binomtest(only_a, n, 0.5).pvalue)


def paired_mean(name: str, a: list[float], b: list[float]) -> MeanComparison:
    """``MeanComparison`` of two equally long per-episode series, paired by position (scipy's
    paired t test and its interval)."""
    from scipy.stats import ttest_rel

    a, b = np.asarray(a, float), np.asarray(b, float)
    diff = float((b - a).mean())
    if len(a) < 2 or np.ptp(b - a) == 0:  # every difference the same: no spread to test against
        return MeanComparison(name, float(a.mean()), float(b.mean()), diff, (diff, diff), 1.0 if diff == 0 else 0.0)
    test = ttest_rel(b, a)
    ci = test.confidence_interval(0.95)
    return MeanComparison(name, float(a.mean()), float(b.mean()), diff, (float(ci.low), float(ci.high)), float(test.pvalue))


def _load(run_dir: Path) -> tuple[dict, dict[int, dict]]:
    """(run.json, {seed: episode record}) of a bench results directory."""
    run_dir = Path(run_dir)
    episodes, run_file = run_dir / "episodes.jsonl", run_dir / "run.json"
    for path in (episodes, run_file):
        if not path.is_file():
            raise FileNotFoundError(f"{path}: not found (a map-sim bench --out directory holds it)")
    return read_run_file(run_file), {r["seed"]: r for r in read_episodes(episodes).records}


def _load_pooled(run_dirs: Sequence[Path]) -> tuple[dict, dict[int, dict]]:
    """One side of a comparison split across directories that drove disjoint episodes of one
    scenario (a head's training seeds sharing a family's episodes): the first's run.json and
    every directory's episodes. ValueError naming the file where two drove the same seed."""
    run, by_seed = _load(run_dirs[0])
    for run_dir in run_dirs[1:]:
        other, more = _load(run_dir)
        if other.get("scenario") != run.get("scenario"):
            raise ValueError(f"{Path(run_dir) / 'run.json'}: field 'scenario' is {other.get('scenario')!r}, "
                             f"{Path(run_dirs[0]) / 'run.json'} has {run.get('scenario')!r}: not one pool of episodes")
        twice = sorted(set(by_seed) & set(more))
        if twice:
            raise ValueError(f"{Path(run_dir) / 'episodes.jsonl'}: seed {twice[0]} is driven by another directory of "
                             "the pool too: a pool's directories drive disjoint episodes")
        by_seed.update(more)
    return run, by_seed


def compare_runs(dir_a: Path | Sequence[Path], dir_b: Path | Sequence[Path]) -> RunComparison:
    """Compare the episodes two bench directories both ran; either side may be a list of
    directories that drove disjoint episodes, pooled as one run (``_load_pooled``; its label
    and config are its first's). Refused (ValueError naming the file and field) where they are
    not the same episodes: another scenario, or a seed whose map differs; or where they share
    no seed."""
    pools = [[Path(d)] if isinstance(d, (str, Path)) else [Path(p) for p in d] for d in (dir_a, dir_b)]
    (run_a, by_seed_a), (run_b, by_seed_b) = (_load_pooled(pool) for pool in pools)
    dir_a, dir_b = (pool[0] for pool in pools)
    if run_a.get("scenario") != run_b.get("scenario"):
        raise ValueError(f"{Path(dir_b) / 'run.json'}: field 'scenario' is {run_b.get('scenario')!r}, "
                         f"{Path(dir_a) / 'run.json'} has {run_a.get('scenario')!r}: not the same episodes")
    paired = sorted(set(by_seed_a) & set(by_seed_b))
    if not paired:
        raise ValueError(f"{dir_a} and {dir_b} share no episode seed: nothing to pair")
    for seed in paired:
        if by_seed_a[seed].get("map_id") != by_seed_b[seed].get("map_id"):
            raise ValueError(f"{Path(dir_b) / 'episodes.jsonl'}: seed {seed}'s field 'map_id' is "
                             f"{by_seed_b[seed].get('map_id')!r}, {dir_a} has {by_seed_a[seed].get('map_id')!r}: "
                             "not the same episode")
    rates, means = [], []
    for name, metric in METRICS.items():
        if metric.timing:
            continue
        a = [float(by_seed_a[s]["metrics"][name]) for s in paired]
        b = [float(by_seed_b[s]["metrics"][name]) for s in paired]
        if metric.kind == "rate":
            only_a = sum(x > y for x, y in zip(a, b))
            only_b = sum(y > x for x, y in zip(a, b))
            rates.append(RateComparison(name, round(sum(a)), round(sum(b)), only_a, only_b, mcnemar_p(only_a, only_b)))
        else:
            means.append(paired_mean(name, a, b))
    kinds = sorted({by_seed_a[s]["termination"] for s in paired} | {by_seed_b[s]["termination"] for s in paired})
    terminations = {k: (sum(by_seed_a[s]["termination"] == k for s in paired),
                        sum(by_seed_b[s]["termination"] == k for s in paired)) for k in kinds}
    config_a, config_b = run_a.get("config"), run_b.get("config")
    diff = config_differences(config_a, config_b) if isinstance(config_a, dict) and isinstance(config_b, dict) else []
    return RunComparison(
        str(run_a.get("policy")), str(run_b.get("policy")), str(run_a.get("scenario")), tuple(paired),
        tuple(sorted(set(by_seed_a) - set(by_seed_b))), tuple(sorted(set(by_seed_b) - set(by_seed_a))),
        tuple(diff), tuple(rates), tuple(means), terminations,
    )
