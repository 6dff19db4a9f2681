"""A benchmark run: policies on one scenario over consecutive seeds, written as it goes."""

from __future__ import annotations

import dataclasses
import json
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from map_sim.events import route_progress_m
from map_sim.metrics.aggregate import aggregate, score_episode
from map_sim.metrics.facts import EpisodeFacts
from map_sim.planner_trace import info_by_situation
from map_sim.results import EpisodeWriter, config_dict, write_summary
from map_sim.rollout import RunConfig
from map_sim.runs.executors import Executor, run_jobs
from map_sim.runs.jobs import EpisodeJob, PolicyRecipe, config_hash
from map_sim.runs.sinks import RecordRerun, TracePlanner
from map_sim.scenarios import get_scenario
from map_sim.types import COMMAND_NAMES, EpisodeLog
from map_sim.v2x.accounting import v2x_accounting, v2x_summary

CALIBRATION_POLICIES = ("expert", "constant-velocity")


def episode_record(log: EpisodeLog, job: EpisodeJob) -> dict:
    """The JSON line written for one finished episode of ``job``; its checkpoint and config
    hashes are how a resumed run recognises it."""
    facts = EpisodeFacts(log)
    spec = get_scenario(log.context.scenario_id)
    return {
        "scenario": log.context.scenario_id,
        "policy": log.policy,
        "checkpoint_sha256": job.policy.checkpoint_sha256,
        "config_hash": config_hash(job.config),
        "seed": log.context.seed,
        "split": spec.split_of(log.context.seed).name,
        "map_id": spec.map_id(log.context.seed),
        "termination": log.termination,
        **({"error": log.error} if log.error else {}),
        "steps": len(log.frames) - 1,
        "sim_time_s": float(log.times[-1]),
        "route_length_m": log.context.route.length,
        "route_command": COMMAND_NAMES[log.context.route.command],
        "metrics": score_episode(log, facts),  # the contacts below share its analysis
        "contacts": [dataclasses.asdict(c) for c in facts.contacts],
        **simulator_contacts(log),
        **against_log(log),
        **v2x_accounting(log),
    }


def against_log(log: EpisodeLog) -> dict:
    """``{"log": {"sequence", "final_offset_m", "progress_m", "log_progress_m"}}`` for a replayed
    log: how far the ego ends from where the logged ego was at the same time, and how far each
    got along the route by then; ``{}`` where the scenario replays no log."""
    logged = log.context.logged_ego
    if logged is None:
        return {}
    end = log.frames[-1].world
    logged_xy = logged.xy_at(end.time)
    progress = route_progress_m(log.context.route, np.stack([end.ego.xy, logged_xy]))
    return {
        "log": {
            "sequence": logged.sequence,
            "final_offset_m": float(np.hypot(*(end.ego.xy - logged_xy))),
            "progress_m": float(progress[0]),
            "log_progress_m": float(progress[1]),
        }
    }


def simulator_contacts(log: EpisodeLog) -> dict:
    """``{"simulator_contacts": [{"step", "agent_id", "type"}]}``: the simulator's own collision
    report beside our ``contacts`` (SUMO's list, debounced to onsets); ``{}`` on a simulator
    that reports none."""
    if all(f.world.simulator_contacts is None for f in log.frames):
        return {}
    return {
        "simulator_contacts": [
            {"step": step, "agent_id": agent, "type": kind}
            for step, frame in enumerate(log.frames)
            for agent, kind in frame.world.simulator_contacts or ()
        ]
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


@dataclass(frozen=True)
class BenchRun:
    """One policy's part of a benchmark and the directory its results go to. ``share`` (k, n):
    the run drives every n-th of the benchmark's seeds from the k-th (k = 0..n-1), so n runs
    of one head's training seeds split the episodes between them; (0, 1), every seed."""

    policy: PolicyRecipe
    out_dir: Path
    share: tuple[int, int] = (0, 1)

    def seeds(self, seeds: list[int]) -> list[int]:
        k, n = self.share
        if not 0 <= k < n:
            raise ValueError(f"{self.policy.label}: share {self.share} must be (k, n) with 0 <= k < n")
        if len(seeds) < n:
            raise ValueError(f"{self.policy.label}: {len(seeds)} episodes cannot be shared by {n} runs")
        return shared_seeds(seeds, self.share)


def shared_seeds(seeds: Sequence[int], share: tuple[int, int]) -> list[int]:
    """The seeds that share (k, n) drives: every n-th of ``seeds`` from the k-th."""
    k, n = share
    return list(seeds[k::n])


def run_description(scenario_id: str, recipe: PolicyRecipe, config: RunConfig, scenario_options: dict | None = None) -> dict:
    """What every episode of a results directory shares (``results.EpisodeWriter``), with the
    scenario options where there are any (a replay's SPD root and agent mode)."""
    return {
        "scenario": scenario_id,
        **({"scenario_options": dict(sorted(scenario_options.items()))} if scenario_options else {}),
        "policy": recipe.label,
        "checkpoint": recipe.checkpoint,
        "checkpoint_sha256": recipe.checkpoint_sha256,
        "config_hash": config_hash(config),
        "config": config_dict(config),
    }


def run_bench(
    scenario: str,
    runs: list[BenchRun],
    episodes: int,
    seed: int | None,
    executor: Executor,
    config: RunConfig | None = None,
    split: str = "test",
    retries: int = 0,
    record_dir: Path | None = None,
    on_episode: Callable[[str, dict | None], None] | None = None,
    on_recovered: Callable[[str], None] | None = None,
    scenario_options: dict[str, str] | None = None,
    trace_planner: bool = False,
) -> dict[str, dict]:
    """Run every policy of ``runs`` on ``episodes`` seeds (``seed`` … ``seed + episodes - 1``,
    all in ``split``, else ValueError; ``seed`` None starts at the split's first) as one list of jobs on ``executor``; returns
    ``{policy label: summary}``.

    Each run's ``episodes.jsonl`` gets a line the moment its episode is done (in seed order);
    episodes already there are kept, not rerun (``results.EpisodeWriter`` checks they belong
    to the same run). A job that fails ``retries + 1`` times is listed in the summary's
    ``failures``. ``on_episode(label, record)`` is called for every episode, resumed or new
    (record None for a failure); ``on_recovered`` with each truncated line that was dropped.
    With ``record_dir`` every new episode is also written there as a rerun ``.rrd`` (its path
    in the record's ``recording``); with ``trace_planner`` its planner calls are kept in the
    record's ``planner_trace`` (``map_sim.planner_trace``). ``scenario_options`` set the scenario's options (an SPD
    replay's root and agent mode) in every job and in the run's description.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    config = config or RunConfig()
    options = dict(scenario_options or {})
    spec = get_scenario(scenario).with_options(options)
    seeds = spec.split_seeds(split, seed, episodes)
    writers = {}
    run_seeds = {run.policy.label: run.seeds(seeds) for run in runs}
    for run in runs:
        writer = EpisodeWriter(run.out_dir, run_description(spec.id, run.policy, config, options))
        writers[run.policy.label] = writer
        for line in writer.recovered:
            if on_recovered:
                on_recovered(line)
        for record in writer.records:
            if on_episode and record["seed"] in run_seeds[run.policy.label]:
                on_episode(run.policy.label, record)
    products = {"recording": RecordRerun(str(record_dir), config_dict(config))} if record_dir is not None else {}
    if trace_planner:
        products["planner_trace"] = TracePlanner()
    sinks = tuple(products.values())
    jobs = [
        EpisodeJob(spec.id, s, run.policy, config, sinks, scenario_options=tuple(sorted(options.items())))
        for run in runs
        for s in run_seeds[run.policy.label]
        if s not in writers[run.policy.label].done_seeds
    ]
    failures: dict[str, list[dict]] = {label: [] for label in writers}
    for outcome in run_jobs(jobs, executor, retries):
        label = outcome.job.policy.label
        if outcome.ok:
            record = {**outcome.record, **dict(zip(products, outcome.products))}
            writers[label].append(record)
        else:
            record = None
            failures[label].append({"seed": outcome.job.seed, "reason": outcome.failure, "attempts": outcome.attempts})
        if on_episode:
            on_episode(label, record)
    summaries = {}
    for run in runs:
        label = run.policy.label
        summary = bench_summary(
            spec.id, run.policy, run_seeds[label], config, writers[label].records, failures[label], executor, split
        )
        if run.share != (0, 1):
            summary["share"] = {"of": len(seeds), "every": run.share[1], "from": run.share[0]}
        if options:
            summary = {"scenario": summary["scenario"], "scenario_options": dict(sorted(options.items())), **summary}
        write_summary(run.out_dir, summary)
        summaries[label] = summary
    return summaries


def finished_episodes(runs: list[BenchRun], seeds: list[int]) -> int:
    """Episodes of ``seeds`` on disk in the runs' directories (after an interrupt: what the
    files hold, whether or not the progress display saw the last one)."""
    wanted, total = set(seeds), 0
    for run in runs:
        path = Path(run.out_dir) / "episodes.jsonl"
        for line in path.read_text().splitlines() if path.exists() else []:
            try:
                total += json.loads(line).get("seed") in wanted
            except (json.JSONDecodeError, AttributeError, TypeError):
                continue  # a line cut short: not finished
    return total


def bench_summary(
    scenario_id: str, recipe: PolicyRecipe, seeds: list[int], config: RunConfig, records: list[dict],
    failures: list[dict], executor: Executor, split: str,
) -> dict:
    """The summary of one policy's run over ``seeds``: every seed must be accounted for exactly
    once, as an episode record or a failure."""
    by_seed = {r["seed"]: r for r in records if r["seed"] in seeds}
    failed = [f["seed"] for f in failures]
    accounted = sorted(list(by_seed) + failed)
    if accounted != seeds:
        raise RuntimeError(f"{recipe.label}: seeds accounted for {accounted} != expected {seeds}")
    chosen = [by_seed[s] for s in seeds if s in by_seed]
    return {
        "scenario": scenario_id,
        "policy": recipe.label,
        "checkpoint": recipe.checkpoint,
        "checkpoint_sha256": recipe.checkpoint_sha256,
        "split": split,
        "episodes": len(seeds),
        "seed": seeds[0],
        "seeds": list(seeds),  # which episodes these are (a share's are every n-th of the split's)
        "completed": len(chosen),
        "failures": failures,
        "config": config_dict(config),
        "config_hash": config_hash(config),
        "executor": executor.description,
        **episode_statistics(chosen),
    }


def episode_statistics(records: list[dict]) -> dict:
    """What a summary says about its episode ``records``: metrics with intervals, terminations,
    the same by route command, planner traces and V2X accounting."""
    return {
        "metrics": aggregate([r["metrics"] for r in records]) if records else {},
        "terminations": count_terminations(records),
        "by_command": by_route_command(records),
        **planner_info(records),
        **v2x_summary(records),
    }


def pooled_summary(label: str, parts: list[tuple[dict, list[dict]]]) -> dict:
    """One summary of several runs' episodes, ``parts`` (summary, its episode records): the
    training seeds of one head that shared a family's episodes (``BenchRun.share``), scored
    as one run over all of them."""
    summaries = [s for s, _ in parts]
    records = sorted((r for _, rs in parts for r in rs), key=lambda r: r["seed"])
    return {
        "scenario": summaries[0]["scenario"],
        "policy": label,
        "pooled_from": [s["policy"] for s in summaries],
        "checkpoint_sha256": [s["checkpoint_sha256"] for s in summaries],
        "split": summaries[0]["split"],
        "episodes": sum(s["episodes"] for s in summaries),
        "seed": min(s["seed"] for s in summaries),
        "seeds": sorted(seed for s in summaries for seed in s["seeds"]),
        "completed": len(records),
        "failures": [f for s in summaries for f in s["failures"]],
        **episode_statistics(records),
    }


def planner_info(records: list[dict]) -> dict:
    """``{"planner_info": {scalar: {command: {speed band: {"calls", "mean", "sd"}}}}}`` over
    the records' planner traces (MAP's ``alpha`` by command and speed); ``{}`` where none was
    traced. Each group counts planner calls, not episodes."""
    traces = [r["planner_trace"] for r in records if "planner_trace" in r]
    names = sorted({name for t in traces for name in t["info"]})
    return {"planner_info": {name: info_by_situation(traces, name) for name in names}} if traces else {}
