"""A benchmark run: one policy on one scenario over consecutive seeds, written as it goes."""

from __future__ import annotations

import dataclasses
from collections import Counter
from pathlib import Path
from typing import Callable

from map_sim.metrics.aggregate import aggregate, score_episode
from map_sim.metrics.facts import EpisodeFacts
from map_sim.policy import make_policy
from map_sim.results import EpisodeWriter, config_dict, write_summary
from map_sim.rollout import ClosedLoop, RunConfig, run_episode
from map_sim.scenarios import get_scenario
from map_sim.types import COMMAND_NAMES, EpisodeLog

CALIBRATION_POLICIES = ("expert", "constant-velocity")


def episode_record(log: EpisodeLog) -> dict:
    """The JSON line written for one finished episode."""
    facts = EpisodeFacts(log)
    return {
        "scenario": log.context.scenario_id,
        "policy": log.policy,
        "seed": log.context.seed,
        "termination": log.termination,
        "steps": len(log.frames) - 1,
        "sim_time_s": float(log.times[-1]),
        "route_length_m": log.context.route.length,
        "route_command": COMMAND_NAMES[log.context.route.command],
        "metrics": score_episode(log),
        "contacts": [dataclasses.asdict(c) for c in facts.contacts],
    }


def count_terminations(records: list[dict]) -> dict[str, int]:
    """``{termination: episodes}`` over episode records, keys sorted."""
    return dict(sorted(Counter(r["termination"] for r in records).items()))


def by_route_command(records: list[dict]) -> dict[str, dict]:
    """Episode records grouped by the route's overall turn: ``{command: {"episodes",
    "terminations", "metrics"}}`` (``metrics`` as in the summary). Where a scenario's routes
    differ in kind, a mean over all episodes hides which kind fails (on intersection, every
    left turn of a planner can end off-road while its straight and right routes finish).
    Records written before ``route_command`` existed are left out."""
    groups: dict[str, list[dict]] = {}
    for r in records:
        if "route_command" in r:
            groups.setdefault(r["route_command"], []).append(r)
    return {
        command: {
            "episodes": len(rs),
            "terminations": count_terminations(rs),
            "metrics": aggregate([r["metrics"] for r in rs]),
        }
        for command, rs in sorted(groups.items())
    }


def run_bench(
    scenario: str,
    policy: str,
    episodes: int,
    seed: int,
    out_dir: Path,
    config: RunConfig | None = None,
    on_episode: Callable[[dict], None] | None = None,
    record_dir: Path | None = None,
    checkpoint: Path | None = None,
) -> dict:
    """Run ``episodes`` episodes (seeds ``seed`` … ``seed + episodes - 1``) and write
    ``out_dir/episodes.jsonl`` line by line and ``out_dir/summary.json`` at the end.

    Episodes already in ``episodes.jsonl`` for the same scenario and policy are kept, not rerun.
    ``on_episode`` is called with each record (new or resumed) for progress display. With
    ``record_dir`` every newly run episode is also written there as a rerun ``.rrd``
    (its path in the record's ``recording``); without it nothing is traced or recorded.
    ``checkpoint`` replaces a learned policy's shipped weights (see ``make_policy``).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    config = config or RunConfig()
    spec = get_scenario(scenario)
    planner = make_policy(policy, checkpoint)
    if record_dir is not None:
        from map_sim.record.rerun import TracingPolicy, record_episode

        planner = TracingPolicy(planner)
    writer = EpisodeWriter(out_dir, spec.id, planner.name)
    seeds = list(range(seed, seed + episodes))
    loop = ClosedLoop(spec, config)
    try:
        for s in seeds:
            resumed = [r for r in writer.records if int(r["seed"]) == s]
            if resumed:
                record = resumed[0]
            else:
                log = run_episode(spec, planner, s, loop=loop)
                record = episode_record(log)
                if record_dir is not None:
                    rrd = Path(record_dir) / f"{spec.id}-{planner.name}-seed{s}.rrd"
                    record_episode(rrd, log, planner.trace, record["metrics"], config_dict(config))
                    record["recording"] = str(rrd)
                writer.append(record)
            if on_episode:
                on_episode(record)
    finally:
        loop.close()
    by_seed = {int(r["seed"]): r for r in writer.records}
    records = [by_seed[s] for s in seeds]
    summary = {
        "scenario": spec.id,
        "policy": planner.name,
        "checkpoint": str(checkpoint) if checkpoint is not None else None,
        "episodes": episodes,
        "seed": seed,
        "config": config_dict(config),
        "metrics": aggregate([r["metrics"] for r in records]),
        "terminations": count_terminations(records),
        "by_command": by_route_command(records),
    }
    write_summary(out_dir, summary)
    return summary
