"""The ``map-sim`` command line."""

from __future__ import annotations

import hashlib
import json
import math
import os
import signal
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

app = typer.Typer(add_completion=False, no_args_is_help=True, help="Closed- and open-loop benchmarks for driving planners.")
console = Console()
err = Console(stderr=True)

WORKERS_HELP = "Workers (processes or Ray actors); default one per core, at most one per episode."
DEVICE_HELP = "Torch device the network trains on: cpu, or cuda[:N] where one is here (episodes are still collected on CPU workers)."


def checked_device(device: str) -> None:
    """Fail in one line unless torch has ``device`` here (checked before any episode runs)."""
    from map_sim.devices import torch_device

    try:
        torch_device(device)
    except ValueError as exc:
        fail(str(exc))


TABLE_METRICS = (
    "success_rate",
    "collision_rate",
    "at_fault_collision_rate",
    "offroad_rate",
    "route_completion",
    "min_ttc",
    "ttc_ok_rate",
    "comfort_ok_rate",
    "score",
    "plan_latency_ms",
    "plan_invalid",
)


def progress_bar(*extra) -> Progress:
    """The one progress-bar style of every long command."""
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), *extra)
    return Progress(*columns, console=console)


def one_line(text: str) -> str:
    """``text`` with control characters (a newline in a file's key, say) escaped."""
    return "".join(c if c.isprintable() else c.encode("unicode_escape").decode() for c in text)


def fail(message: str, code: int = 2) -> None:
    err.print(f"[bold red]error:[/] {escape(one_line(message))}", highlight=False, soft_wrap=True)  # one line, however long
    raise typer.Exit(code)


def check_checkpoint(policy: str, checkpoint: Optional[Path], flag: str, channels: tuple[str, ...] | None = None) -> str:
    """The run's policy label. A checkpoint is loaded once now, so a bad file fails before any
    work; given the observation's BEV ``channels``, so is the policy (shipped weights too), and
    one whose network reads another number of channels fails in one line (not in every episode)."""
    if checkpoint is None and channels is None:
        return policy
    from map_sim.policy import make_policy

    try:
        loaded = make_policy(policy, checkpoint)
    except (FileNotFoundError, ValueError) as exc:
        fail(f"{flag}: {exc}")
    reads = getattr(loaded, "bev_channels", None)
    if channels is not None and reads is not None and reads != len(channels):
        hint = ("; pass --bev-signals (trained with the signals channel)" if reads == len(channels) + 1 and "signals" not in channels
                else "; drop --bev-signals (trained without the signals channel)" if reads == len(channels) - 1 and "signals" in channels
                else "")
        fail(f"--policy: {loaded.name} reads {reads} BEV channels, the observation has {len(channels)} "
             f"({', '.join(channels)}){hint}")
    return loaded.name if checkpoint is not None else policy


def check_out_dir(path: Path, flag: str) -> Path:
    """Create ``path`` (a directory results go to) now, so that a file in the way or an
    unwritable place fails in one line before any episode runs."""
    if path.exists() and not path.is_dir():
        fail(f"{flag}: {path} is a file, not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".map-sim-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        fail(f"{flag}: cannot write to {path} ({exc.strerror or exc})")
    return path


def replay_options(
    spec, spd: Path | None, agents: str | None, split: str, seed: int | None, episodes: int | None,
    sequences: list[str] | None = None,
) -> tuple[dict, int]:
    """The scenario options of ``--spd`` / ``--agents`` / ``--sequences`` and the episode
    count: ``--episodes``, else 20, else on a replay every (chosen) sequence of the split from
    ``--seed`` on."""
    from map_sim.backends.replay import split_sequences
    from map_sim.backends.replay_agents import AGENT_MODES
    from map_sim.dair.format import SpdFormatError

    options = {}
    if spd is not None:
        options["spd_root"] = str(spd.resolve())
    if agents is not None:
        if agents not in AGENT_MODES:
            fail(f"--agents: {agents!r} is not one of {', '.join(AGENT_MODES)}")
        options["agents"] = agents
    if sequences:
        options["sequences"] = ",".join(sorted(set(sequences)))
    try:
        spec.with_options(options)
    except ValueError as exc:
        flag = "--spd" if spd is not None else "--agents" if agents is not None else "--sequences"
        fail(f"{flag}: {exc}")
    if "spd_root" not in spec.options:
        return options, episodes or 20
    if spd is None:
        fail(f"--spd: scenario {spec.id} replays the sequences of a V2X-Seq-SPD root; give --spd ROOT (map-sim export-spd writes one)")
    try:
        chosen = split_sequences(spec.with_options(options)).get(split, [])
    except SpdFormatError as exc:
        fail(f"{'--sequences' if exc.field == 'vehicle_sequence' else '--spd'}: {exc}")  # a chosen id missing
    if episodes is None:
        first = spec.split(split).first_seed if split in [s.name for s in spec.splits] else 0
        episodes = len(chosen) - ((seed - first) if seed is not None else 0)
        if episodes < 1:
            among = " among --sequences" if sequences else ""
            fail(f"--spd: {spd} has no {split} sequences{among}{' from --seed on' if seed is not None else ''} (the split of each is in its splits.json)")
    return options, episodes


def default_policy() -> str:
    """The MAP planner when installed, else the expert."""
    from map_sim.policy import policy_names

    return "map" if "map" in policy_names() else "expert"


EXECUTOR_HELP = "Where episodes run: local (this process), process (a pool of --workers processes) or ray."


def open_executor(executor: Optional[str], workers: Optional[int], ray_address: Optional[str],
                  episode_timeout: Optional[float], jobs: int):
    """The executor of the run's flags. --workers defaults to one per core (never more than
    ``jobs``); more than one worker defaults to the process pool."""
    from map_sim.runs import EXECUTORS, default_workers, make_executor

    if workers is None:
        workers = 1 if executor == "local" else default_workers(jobs)
    if executor is not None:
        kind = executor
    elif ray_address is not None:
        kind = "ray"
    else:
        kind = "local" if workers == 1 else "process"
    if kind not in EXECUTORS:
        fail(f"--executor: unknown executor {kind!r}; valid: {', '.join(EXECUTORS)}")
    if ray_address is not None and kind != "ray":
        fail(f"--ray-address needs --executor ray, not {kind}")
    if kind == "local" and workers != 1:
        fail(f"--workers: the local executor runs one worker, got {workers}; use --executor process")
    if episode_timeout is not None and not (episode_timeout > 0 and math.isfinite(episode_timeout)):
        fail(f"--episode-timeout must be a finite number of seconds > 0, got {episode_timeout}")
    if ray_address is not None:
        from map_sim.runs.executors import check_ray_address

        try:
            check_ray_address(ray_address)  # before Ray, which waits minutes for a cluster that is not there
        except ValueError as exc:
            fail(f"--ray-address: {exc}")
        except ConnectionError as exc:
            fail(f"--ray-address: cannot connect to {ray_address} ({exc})")
    try:
        return make_executor(kind, workers, episode_timeout, None, ray_address)
    except ValueError as exc:
        fail(f"--executor: {exc}")
    except (ConnectionError, RuntimeError, TimeoutError) as exc:
        # Ray's own message does not say that a refused token is the reason
        hint = ("; a cluster started by `ray start` (token authentication, Ray's default since 2.59) also "
                "needs RAY_AUTH_MODE=token here" if "RAY_AUTH_MODE" not in os.environ else "")
        fail(f"--ray-address: cannot connect to {ray_address} ({exc}){hint}")


@contextmanager
def stop_on_sigterm():
    """SIGTERM stops the run like Ctrl-C: as a KeyboardInterrupt in the main process."""

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def stopped(done: int, total: int, where: str) -> None:
    """Report an interrupted run (what finished, where, how to resume) and exit 130."""
    err.print(
        f"interrupted: {done} of {total} episodes finished and kept in {where}; rerun the same command to resume",
        highlight=False, soft_wrap=True,
    )
    raise typer.Exit(130)


def resumable_stop(root: Path) -> None:
    """Report an interrupted multi-step run (a chain, a study) and exit 130."""
    err.print(f"interrupted: everything finished is kept in {root}; rerun the same command to resume", highlight=False)
    raise typer.Exit(130)


def v2x_config(payload: str, **channel):
    """The V2X link of ``--v2x`` and its channel flags (``ChannelConfig`` fields; unset: its
    defaults, an ideal link); one-line errors name the flag."""
    from map_sim.v2x.channel import ChannelConfig
    from map_sim.v2x.link import V2XConfig
    from map_sim.v2x.payload import PAYLOADS

    if payload not in PAYLOADS:
        fail(f"--v2x: {payload!r} is not one of {', '.join(PAYLOADS)}")
    flags = {"latency_ms": "--latency-ms", "loss": "--loss", "burst": "--burst", "bandwidth_bps": "--bandwidth",
             "range_m": "--v2x-range"}
    try:
        config = ChannelConfig(**channel)
    except ValueError as exc:
        name = str(exc).split()[0]
        fail(f"{flags.get(name, '--v2x')}: {exc}")
    return V2XConfig(payload, config)


@app.command()
def bench(
    scenario: str = typer.Option("intersection", help="Scenario id or bare name (newest version)."),
    policy: Optional[str] = typer.Option(None, help="Registered policy (default: map if installed, else expert)."),
    split: str = typer.Option("test", help="Episodes from this split of the scenario: train | dev | test."),
    episodes: Optional[int] = typer.Option(None, min=1, help="Number of episodes (seeds seed … seed+N-1 of the split; default 20, on spd-replay every sequence of the split)."),
    seed: Optional[int] = typer.Option(None, min=0, help="First episode seed (default: the split's first)."),
    spd: Optional[Path] = typer.Option(None, help="spd-replay: the V2X-Seq-SPD root whose sequences are replayed (e.g. from export-spd)."),
    agents: Optional[str] = typer.Option(None, help="spd-replay: the other road users, log (as logged) | reactive (IDM once the ego is in the way)."),
    sequences: Optional[list[str]] = typer.Option(None, help="spd-replay: replay only these sequence ids (repeatable); default all of the split."),
    official_val: bool = typer.Option(False, help="spd-replay: replay the official SPD val sequences (UniV2X split)."),
    out: Optional[Path] = typer.Option(None, help="Output directory (default runs/bench/SCENARIO/POLICY)."),
    calibrate: bool = typer.Option(True, help="Also run the expert and constant-velocity baselines on the same seeds."),
    on_collision: str = typer.Option("end", help="What a collision does to the episode: end | continue."),
    sim_hz: int = typer.Option(10, min=1, help="Simulator rate (Hz)."),
    plan_hz: float = typer.Option(2.0, min=0.01, help="Planner rate (Hz); sim_hz must be a whole multiple."),
    time_limit: Optional[float] = typer.Option(None, min=0.1, help="Episode time limit (s); default: the scenario's."),
    record: Optional[Path] = typer.Option(None, help="Write one rerun .rrd per episode into this directory."),
    checkpoint: Optional[Path] = typer.Option(None, help="Weights for a learned --policy instead of the shipped ones."),
    executor: Optional[str] = typer.Option(None, help=EXECUTOR_HELP),
    workers: Optional[int] = typer.Option(None, min=1, help=WORKERS_HELP),
    ray_address: Optional[str] = typer.Option(None, help="Connect to this Ray cluster (default: start a local Ray)."),
    retries: int = typer.Option(1, min=0, help="Reruns of an episode that raised, timed out or lost its worker."),
    episode_timeout: Optional[float] = typer.Option(None, help="Seconds after which an episode is stopped and counted failed."),
    bev_signals: bool = typer.Option(False, "--bev-signals", help="Add the BEV's signals channel (stop bars of red and amber lights; SUMO scenarios)."),
    openloop: bool = typer.Option(False, "--openloop", help="spd-replay: also score each policy open loop on the same sequences (score-openloop) and print both side by side."),
    trace_planner: bool = typer.Option(False, "--trace-planner", help="Keep every planner call's command, speed and reported scalars (MAP's alpha) in episodes.jsonl; summarised by command and speed."),
    set_: Optional[list[str]] = typer.Option(None, "--set", help="Override any run-config field, KEY=VALUE (repeatable), e.g. observation.ego_status.speed_noise=0.5 or observation.perception.dropout=0.3."),
    v2x: str = typer.Option("none", "--v2x", help="What the scenario's roadside units send the ego: none | bev | boxes | map (bytes/s in every episode line and the summary)."),
    latency_ms: float = typer.Option(0.0, min=0.0, help="--v2x: link latency (ms), rounded to whole simulator frames."),
    loss: float = typer.Option(0.0, min=0.0, help="--v2x: message loss rate in [0, 1)."),
    burst: float = typer.Option(1.0, min=1.0, help="--v2x: mean loss-burst length in messages (Gilbert-Elliott); 1 = independent losses."),
    bandwidth: Optional[float] = typer.Option(None, help="--v2x: link cap in bytes/s; a message over it is not sent (default: no cap)."),
    v2x_range: Optional[float] = typer.Option(None, help="--v2x: unit-to-ego radio range (m); default: no limit."),
) -> None:
    """Run POLICY closed loop on SCENARIO and write summary.json and episodes.jsonl."""
    from map_sim.bench import CALIBRATION_POLICIES, BenchRun, finished_episodes, run_bench
    from map_sim.config_overrides import apply_overrides
    from map_sim.observe.builder import ObservationConfig
    from map_sim.policy import policy_names
    from map_sim.registry import UnknownNameError
    from map_sim.results import EpisodeFileError
    from map_sim.rollout import RunConfig
    from map_sim.runs import PolicyRecipe
    from map_sim.scenarios import get_scenario, scenario_ids

    try:
        spec = get_scenario(scenario)
        link = v2x_config(v2x, latency_ms=latency_ms, loss=loss, burst=burst, bandwidth_bps=bandwidth, range_m=v2x_range)
        if link.active and spec.roadside is None:
            fail(f"--v2x: scenario {spec.id} declares no roadside units (those that do: "
                 f"{', '.join(s for s in scenario_ids() if get_scenario(s).roadside is not None)})")
        config = RunConfig(
            sim_hz=sim_hz, plan_hz=plan_hz, on_collision=on_collision, time_limit_s=time_limit,
            observation=ObservationConfig(signals=bev_signals, v2x=link),
        )
    except UnknownNameError as exc:
        fail(f"--scenario: {exc}")
    except ValueError as exc:
        fail(str(exc).replace("on_collision", "--on-collision").replace("plan_hz", "--plan-hz").replace("sim_hz", "--sim-hz")
             .replace("time_limit_s", "--time-limit"))
    try:
        config = apply_overrides(config, set_ or [])
    except ValueError as exc:
        fail(f"--set {exc}")
    from map_sim.dair.format import VAL_SEQUENCES

    chosen = list(sequences or []) + (list(VAL_SEQUENCES) if official_val else [])
    options, episodes = replay_options(spec, spd, agents, split, seed, episodes, chosen)
    if openloop and "spd_root" not in options:
        fail(f"--openloop: scores replayed sequences; scenario {spec.id} replays none (use --scenario spd-replay --spd ROOT)")
    try:
        seeds = spec.split_seeds(split, seed, episodes)
    except ValueError as exc:
        fail(f"{'--split' if split not in [s.name for s in spec.splits] else '--seed'}: {exc}")
    seed = seeds[0]
    policy = policy or default_policy()
    if policy not in policy_names():
        fail(f"--policy: unknown policy {policy!r}; valid: {', '.join(policy_names())}")
    label = check_checkpoint(policy, checkpoint, "--checkpoint", config.observation.channels)
    replay = f"{Path(options['spd_root']).name}-{options.get('agents', spec.env_config.get('agents'))}" if options.get("spd_root") else ""
    if options.get("sequences"):  # another choice of sequences is another run: its own directory
        replay += "-" + ("official-val" if official_val and not sequences else f"seq-{hashlib.sha1(options['sequences'].encode()).hexdigest()[:8]}")
    root = out or Path("runs") / "bench" / spec.id / replay / split / label
    runs = [BenchRun(PolicyRecipe.of(policy, checkpoint), root)]
    if calibrate:
        runs += [BenchRun(PolicyRecipe(p), root / "calibration" / p) for p in CALIBRATION_POLICIES if p != policy]
    for run in runs:
        check_out_dir(run.out_dir, "--out")
    if record is not None:
        check_out_dir(record, "--record")
    pool = open_executor(executor, workers, ray_address, episode_timeout, episodes * len(runs))

    recordings: list[str] = []
    with progress_bar() as progress, stop_on_sigterm():
        tasks = {run.policy.label: progress.add_task(f"{run.policy.label:>18} on {spec.id}", total=episodes) for run in runs}

        def episode_done(run_label: str, record_line: dict | None) -> None:
            progress.advance(tasks[run_label])
            if record_line is not None and record_line.get("recording"):
                recordings.append(record_line["recording"])

        try:
            summaries = run_bench(
                spec.id, runs, episodes, seed, pool, config, split=split, retries=retries, record_dir=record,
                on_episode=episode_done, on_recovered=lambda line: progress.console.print(f"recovered: {line}", highlight=False, soft_wrap=True),
                scenario_options=options, trace_planner=trace_planner,
            )
        except EpisodeFileError as exc:
            fail(f"--out: {exc}")
        except KeyboardInterrupt:
            progress.stop()
            done = finished_episodes(runs, list(range(seed, seed + episodes)))
            stopped(done, episodes * len(runs), ", ".join(str(r.out_dir / "episodes.jsonl") for r in runs))
        finally:
            pool.close()
    completed = {name: s for name, s in summaries.items() if s["metrics"]}
    if completed:
        console.print(result_table(spec.id, split, episodes, seed, completed))
        if any(s["by_command"] for s in completed.values()):
            console.print(command_table(completed))
        if any(s.get("planner_info") for s in completed.values()):
            console.print(planner_info_table(completed))
    if openloop and completed:
        side_by_side(spec.with_options(options), seeds, runs, completed, root)
    for run in runs:
        console.print(f"{run.policy.label}: {run.out_dir / 'summary.json'}", highlight=False)
    for path in recordings:
        console.print(f"recording: {path}", highlight=False)
    failures = [(name, f) for name, s in summaries.items() for f in s["failures"]]
    for name, f in failures:
        err.print(f"failed: {name} seed {f['seed']} after {f['attempts']} attempt(s): {f['reason']}", highlight=False,
                  soft_wrap=True)
    if failures:
        err.print(f"{len(failures)} episode(s) failed; rerun the same command to retry them", highlight=False)
        raise typer.Exit(1)


def side_by_side(spec, seeds: list[int], runs: list, completed: dict[str, dict], root: Path) -> None:
    """Score each completed run's policy open loop on the sequences its episodes replayed,
    write its ``openloop.json`` and ``ROOT/side_by_side.json``, and print both halves."""
    from map_sim.backends.replay import sequence_for
    from map_sim.dair.side_by_side import COLUMNS, episode_records, format_cell, logged_outcomes, open_loop_result, side_by_side_row

    sequences = sorted({sequence_for(spec, s) for s in seeds})
    rows: dict[str, dict] = {}
    with progress_bar() as progress:
        for run in runs:
            label = run.policy.label
            if label not in completed:
                continue
            task = progress.add_task(f"{label:>18} open loop", total=None)
            result = open_loop_result(Path(spec.env_config["spd_root"]), sequences, run.policy.name, run.policy.checkpoint)
            (run.out_dir / "openloop.json").write_text(json.dumps(result, indent=2))
            rows[label] = side_by_side_row(result, completed[label], episode_records(run.out_dir, seeds))
            progress.update(task, total=1, completed=1)
    outcomes = logged_outcomes(Path(spec.env_config["spd_root"]), sequences)
    (root / "side_by_side.json").write_text(json.dumps(
        {"sequences": sequences, "agents": spec.env_config.get("agents"), "logged_outcomes": outcomes, "rows": rows}, indent=2))
    table = Table(title=f"open loop (OL: UniV2X parity, mean of 2.5/3.5/4.5 s) beside closed loop (CL, {spec.env_config.get('agents')} agents) on {len(sequences)} sequences")
    table.add_column("policy")
    for name, _, _ in COLUMNS:
        table.add_column(name, justify="right")
    for label, row in rows.items():
        table.add_row(label, *(format_cell(row[name]) for name, _, _ in COLUMNS))
    console.print(table)
    if outcomes:
        console.print("the logged episodes ended: " + ", ".join(f"{n} {t}" for t, n in sorted(outcomes.items())), highlight=False)
    console.print(f"side by side: {root / 'side_by_side.json'}", highlight=False)


def result_table(scenario: str, split: str, episodes: int, seed: int, summaries: dict[str, dict]) -> Table:
    table = Table(title=f"{scenario}, {split} split: {episodes} episodes from seed {seed} (mean [95% CI])")
    table.add_column("metric")
    for name in summaries:
        table.add_column(name, justify="right")
    for metric in TABLE_METRICS:
        cells = []
        for s in summaries.values():
            m = s["metrics"][metric]
            lo, hi = m["ci95"]
            cells.append(f"{m['mean']:.3g} [{lo:.3g}, {hi:.3g}]")
        table.add_row(metric, *cells)
    return table


COMMAND_COLUMNS = {"success_rate": "success", "route_completion": "completion", "collision_rate": "collision",
                   "offroad_rate": "off-road"}


def command_table(summaries: dict[str, dict]) -> Table:
    """Means per route command (left / forward / right) of each policy; the terminations per
    command are in summary.json's ``by_command``."""
    table = Table(title="by route command (mean)")
    for column in ("policy", "command", "n", *COMMAND_COLUMNS.values()):
        table.add_column(column, justify="left" if column in ("policy", "command") else "right")
    for name, s in summaries.items():
        for command, group in s["by_command"].items():
            means = [f"{group['metrics'][m]['mean']:.3g}" for m in COMMAND_COLUMNS]
            table.add_row(name, command, str(group["episodes"]), *means)
    return table


def planner_info_table(summaries: dict[str, dict]) -> Table:
    """Each traced scalar's mean ± sd over planner calls, by command and speed band."""
    table = Table(title="planner outputs by command and speed (mean ± sd over planner calls)")
    for column in ("policy", "output", "command", "situation", "calls", "value"):
        table.add_column(column, justify="right" if column in ("calls", "value") else "left")
    for name, s in summaries.items():
        for output, commands in s.get("planner_info", {}).items():
            for command, bands in commands.items():
                for band, g in bands.items():
                    table.add_row(name, output, command, band, str(g["calls"]), f"{g['mean']:.3f} ± {g['sd']:.3f}")
    return table


@app.command()
def collect(
    scenario: str = typer.Option("intersection", help="Scenario id or bare name."),
    episodes: int = typer.Option(100, min=1, help="Number of expert episodes."),
    seed: Optional[int] = typer.Option(None, min=0, help="First episode seed (default: the train split's first)."),
    out: Path = typer.Option(..., help="New directory for the dataset."),
    driver: str = typer.Option("expert", help="Who drives: expert, or a policy the expert then labels (DAgger)."),
    driver_checkpoint: Optional[Path] = typer.Option(None, help="Weights for a learned --driver instead of the shipped ones."),
    labeller: str = typer.Option("expert", help="Who labels a --driver's states: expert | expert-commit (keeps going once it has started from standing)."),
    executor: Optional[str] = typer.Option(None, help=EXECUTOR_HELP),
    workers: Optional[int] = typer.Option(None, min=1, help=WORKERS_HELP),
    ray_address: Optional[str] = typer.Option(None, help="Connect to this Ray cluster (default: start a local Ray)."),
    retries: int = typer.Option(1, min=0, help="Reruns of an episode that raised, timed out or lost its worker."),
    episode_timeout: Optional[float] = typer.Option(None, help="Seconds after which an episode is stopped and counted failed."),
    allow_test_split: bool = typer.Option(False, help="Collect test-split episodes anyway (recorded in meta.json)."),
    bev_signals: bool = typer.Option(False, "--bev-signals", help="Add the BEV's signals channel (stop bars of red and amber lights; SUMO scenarios)."),
) -> None:
    """Record expert rollouts as training samples (see map_sim/dataset.py for the format).

    Test-split episodes are refused unless --allow-test-split."""
    from map_sim.dataset import collect as run_collect
    from map_sim.observe.builder import ObservationConfig
    from map_sim.rollout import RunConfig
    from map_sim.policy import policy_names
    from map_sim.registry import UnknownNameError
    from map_sim.scenarios import get_scenario, refuse_test_split

    try:
        spec = get_scenario(scenario)
    except UnknownNameError as exc:
        fail(f"--scenario: {exc}")
    seed = spec.split("train").first_seed if seed is None else seed
    try:
        refuse_test_split(spec, list(range(seed, seed + episodes)), allow_test_split, "collect")
    except ValueError as exc:
        fail(f"--seed: {exc}")
    if driver not in policy_names():
        fail(f"--driver: unknown policy {driver!r}; valid: {', '.join(policy_names())}")
    check_checkpoint(driver, driver_checkpoint, "--driver-checkpoint")
    from map_sim.dataset import check_labeller

    try:
        check_labeller(labeller)  # before a pool opens
    except ValueError as exc:
        fail(f"--labeller: {exc}")
    if (out / "meta.json").exists():
        fail(f"--out: {out / 'meta.json'} exists: collect into a new --out directory")
    check_out_dir(out, "--out")
    pool = open_executor(executor, workers, ray_address, episode_timeout, episodes)

    total = done = 0
    with progress_bar() as progress, stop_on_sigterm():
        task = progress.add_task(f"collecting {scenario}", total=episodes)

        def advance(_seed: int, n: int) -> None:
            nonlocal total, done
            total += n
            done += 1
            progress.advance(task)

        try:
            meta = run_collect(
                scenario, episodes, seed, out, pool, on_episode=advance, driver=driver,
                driver_checkpoint=driver_checkpoint, retries=retries, allow_test_split=allow_test_split,
                config=RunConfig(observation=ObservationConfig(signals=bev_signals)), labeller=labeller,
            )
        except KeyboardInterrupt:
            progress.stop()
            err.print(f"interrupted: {done} of {episodes} episodes ({total} samples) kept in {out}, readable as a "
                      "dataset; collect the rest into a new --out with --seed past the last one", highlight=False)
            raise typer.Exit(130)
        finally:
            pool.close()
    console.print(f"{total} samples from {len(meta['seeds'])} episodes of {meta['scenario']} in {out}", highlight=False)
    for f in meta["failed"]:
        err.print(f"failed: seed {f['seed']}: {f['reason']} (left out of the dataset)", highlight=False)
    if meta["failed"]:
        raise typer.Exit(1)


@app.command()
def train(
    data: list[Path] = typer.Option(..., help="Directory written by map-sim collect (repeat to combine)."),
    config: str = typer.Option("small", help="Model config: small | paper."),
    out: Path = typer.Option(..., help="Checkpoint to write (safetensors), rewritten every epoch."),
    fusion: str = typer.Option("adaptive", help="adaptive (MAP) | no_pom | no_ep | univ2x | ego_mlp (AD-MLP-style, ego status only) | occ (collision-aware MAP)."),
    epochs: int = typer.Option(12, min=1),
    batch_size: int = typer.Option(32, min=1),
    lr: float = typer.Option(1e-3, min=1e-7),
    seed: int = typer.Option(0, min=0),
    threads: int = typer.Option(2, min=1, help="torch CPU threads."),
    device: str = typer.Option("cpu", help=DEVICE_HELP),
    shift_px: int = typer.Option(0, min=0, help="Lateral shift augmentation: up to this many BEV cells either way (half the samples)."),
    speed_dropout: float = typer.Option(0.0, min=0.0, max=1.0, help="Chance per training sample that its ego speed and longitudinal acceleration read 0 (the plan must come from the BEV)."),
    speed_dropout_below: float = typer.Option(float("inf"), min=0.0, help="--speed-dropout only for samples slower than this (m/s)."),
    speed_noise: float = typer.Option(0.0, min=0.0, help="Std (m/s) of Gaussian noise added to each training sample's ego speed, drawn afresh each time it is drawn."),
    oversample_starts: int = typer.Option(1, min=1, help="Draw each start sample (slower than --start-below, its label going >= 5 m in 5 s) this many times an epoch."),
    start_below: float = typer.Option(1.0, min=0.0, help="--oversample-starts: a start sample is slower than this (m/s)."),
    collision_loss: str = typer.Option(
        "single",
        help="single: one box-overlap term at weight 0.1 | univ2x: UniV2X's three, the ego box enlarged by 0, 0.5 and 1.0 m at weights 2.5, 1.0 and 0.25.",
    ),
    gaussian_nll: float = typer.Option(
        0.0, min=0.0, help="Weight of the decoder's bivariate-Gaussian NLL on each step's displacement (0: sigma and rho unsupervised, as UniV2X)."
    ),
    mask_targets: str = typer.Option(
        "area", help="area: each mask cell's covered fraction | lines: the same, but 1 in every divider or boundary cell a line crosses."
    ),
    plan_head: str = typer.Option(
        "gaussian", help="gaussian: the decoder predicts each step's mu, sigma and rho (UniV2X) | mean: mu alone (no unsupervised sigma and rho)."
    ),
    drop_channels: str = typer.Option(
        "", help="Comma-separated BEV channels (names as in the data's meta.json) the network never sees, e.g. road_surface,lane_markings."
    ),
    resume: bool = typer.Option(False, help="Continue from --out and its .state.pt."),
    overwrite: bool = typer.Option(False, help="Replace an existing --out checkpoint (without it, an existing one is refused)."),
    init_from: Optional[Path] = typer.Option(None, help="Start from this checkpoint's weights (fine-tune; same --config/--fusion)."),
    trainer: str = typer.Option("map", help="Registered trainer (map_sim.trainers entry point)."),
    allow_test_split: bool = typer.Option(False, help="Train on data holding test-split episodes (recorded in the checkpoint)."),
) -> None:
    """Train a planner on collected samples, printing validation L2 and map IoU per epoch."""
    from map_sim.registry import UnknownNameError, load_entry_point

    try:
        run_training = load_entry_point("map_sim.trainers", trainer)
    except UnknownNameError as exc:
        fail(f"--trainer: {exc}")
    checked_device(device)
    with progress_bar(TextColumn("{task.fields[loss]}")) as progress:
        task = progress.add_task("training", total=None, loss="")

        def on_step(epoch: int, step: int, loss: float) -> None:
            progress.update(task, description=f"epoch {epoch + 1}/{epochs}", advance=1, loss=f"loss {loss:.3f}")

        def on_epoch(epoch: int, record: dict) -> None:
            progress.console.print(
                f"epoch {epoch}: train loss {record['train_loss']:.3f}  val L2 avg {record['l2_avg_m']:.3f} m "
                f"(@3 s {record['l2_at_s']['3.0']:.2f} m)  map mIoU {record['map_miou']:.3f} "
                f"(by class {' '.join('-' if x is None else f'{x:.2f}' for x in record['map_iou'])})  "
                + (f"occupancy IoU {record['occupancy_iou']:.3f} (0.5 s {record['occupancy_iou_per_step'][0] or 0:.2f}, "
                   f"5 s {record['occupancy_iou_per_step'][-1] or 0:.2f})  " if "occupancy_iou_per_step" in record else "")
                + f"[{record['elapsed_s'] / 60:.1f} min]",
                highlight=False,
            )

        try:
            run_training(
                data, config, out, fusion=fusion, epochs=epochs, batch_size=batch_size, lr=lr, seed=seed,
                threads=threads, device=device, shift_px=shift_px, speed_dropout=speed_dropout, speed_dropout_below=speed_dropout_below, speed_noise=speed_noise, oversample_starts=oversample_starts, start_below=start_below, collision_loss=collision_loss, gaussian_nll=gaussian_nll,
                mask_targets=mask_targets, drop_channels=drop_channels, plan_head=plan_head, resume=resume, on_step=on_step, on_epoch=on_epoch, init_from=init_from,
                overwrite=overwrite, allow_test_split=allow_test_split,
            )
        except FileExistsError as exc:
            fail(f"--out: {exc}")
        except (FileNotFoundError, ValueError) as exc:
            fail(str(exc))
    console.print(f"checkpoint: {out}", highlight=False)


@contextmanager
def counter(label: str):
    """A progress bar of unknown total and a callback (any arguments) that advances it."""
    with progress_bar() as progress:
        task = progress.add_task(label, total=None)
        yield lambda *_: progress.advance(task)


@contextmanager
def recipe_progress():
    """Callbacks for a training recipe's run: its steps and each epoch's validation L2 printed
    above a bar counting the episodes collected."""
    with progress_bar() as progress:
        task = progress.add_task("collecting", total=None)

        def say(line) -> None:
            progress.console.print(str(line), highlight=False)

        yield {
            "on_event": say,
            "on_episode": lambda seed, n: progress.advance(task),
            "on_epoch": lambda epoch, r: say(f"    epoch {epoch}: val L2 avg {r['l2_avg_m']:.3f} m"),
        }


@app.command()
def chain(
    out: Path = typer.Option(..., help="Working directory (data/<collection>/, round<k>.safetensors); rerun to resume."),
    recipe: Optional[str] = typer.Option(None, help="Recipe (map_sim/study/recipe.py): dagger-8-consolidated (the shipped map's, the default: dagger-8 and a ninth round on the expert data and the last four collections) | dagger-8 (eight DAgger rounds) | dagger-8-mean (dagger-8 without σ, ρ) | dagger-8-mean-consolidated (the full study's: the default without σ, ρ) | dagger-8-nll-consolidated (the default with σ, ρ supervised by a Gaussian NLL) | dagger-8-commit (dagger-8 labelled by expert-commit) | tiny | nll-round0 (round 0 of dagger-8-nll-consolidated) | paper-round0 (map-paper's own, its default: nll-round0 with the paper config)."),
    scenario: str = typer.Option("intersection-v2", help="Scenario whose train split every round collects."),
    head: str = typer.Option("map", help="Head to train, which also drives the DAgger rounds: map | map-no-pom | map-no-ep | univ2x-head | ad-mlp | map-occ (collision-aware) | map-paper (the paper-size config) | map-v2x-bev, map-v2x-boxes, map-v2x-map, univ2x-head-v2x-bev, univ2x-head-v2x-boxes (cooperative)."),
    seed: int = typer.Option(0, min=0, help="Training seed (the episodes are the recipe's)."),
    threads: int = typer.Option(2, min=1, help="torch CPU threads."),
    device: str = typer.Option("cpu", help=DEVICE_HELP),
    executor: Optional[str] = typer.Option(None, help=EXECUTOR_HELP),
    workers: Optional[int] = typer.Option(None, min=1, help=WORKERS_HELP),
    ray_address: Optional[str] = typer.Option(None, help="Connect to this Ray cluster (default: start a local Ray)."),
    retries: int = typer.Option(1, min=0, help="Reruns of an episode that raised, timed out or lost its worker."),
    bev_signals: bool = typer.Option(False, "--bev-signals", help="Collect, train and drive with the BEV's signals channel (SUMO scenarios)."),
) -> None:
    """Train a head by a recipe's DAgger chain: expert data and a first model, then rounds in
    which the latest model drives, the expert labels what it visits and the model is trained
    again; the last round's checkpoint is the result.

    Rerunning resumes: finished collections are kept, an unfinished one is collected again,
    and each training resumes from its last finished epoch."""
    from map_sim.registry import UnknownNameError
    from map_sim.scenarios import get_scenario
    from map_sim.study.recipe import RECIPES, run_recipe
    from map_sim.study.suites import HEADS

    if head not in HEADS:
        fail(f"--head: unknown head {head!r}; valid: {', '.join(HEADS)}")
    own = HEADS[head].recipe
    recipe = recipe or (own.name if own else "dagger-8-consolidated")
    if recipe not in RECIPES:
        fail(f"--recipe: unknown recipe {recipe!r}; valid: {', '.join(RECIPES)}")
    if own is not None and recipe != own.name:
        fail(f"--recipe: head {head} is trained by its own recipe {own.name}, not {recipe}")
    if own is None and RECIPES[recipe].config != "small":
        fail(f"--recipe: {recipe} trains the {RECIPES[recipe].config} config, which only its own head takes")
    try:
        get_scenario(scenario)
    except UnknownNameError as exc:
        fail(f"--scenario: {exc}")
    checked_device(device)
    root = check_out_dir(out, "--out")
    chosen = RECIPES[recipe]
    pool = open_executor(executor, workers, ray_address, None, max(c.episodes for c in chosen.collections))
    try:
        with stop_on_sigterm(), recipe_progress() as callbacks:
            last = run_recipe(chosen, root, scenario, HEADS[head].fusion, head, seed=seed, executor=pool,
                              retries=retries, bev_signals=bev_signals, threads=threads, device=device, v2x=HEADS[head].v2x,
                              **callbacks)
    except KeyboardInterrupt:
        resumable_stop(root)
    except (FileNotFoundError, ValueError, RuntimeError) as exc:
        fail(one_line(str(exc)))
    finally:
        pool.close()
    console.print(f"checkpoint: {last}", highlight=False)


@app.command("chain-status")
def chain_status(
    out: Path = typer.Argument(..., help="A chain's working directory (map-sim chain --out)."),
    shared_data: Optional[Path] = typer.Option(None, help="Where round 0's expert collections live if not in OUT/data (a study's ROOT/train/expert-data)."),
) -> None:
    """Where a chain stands, read from its directory alone: each round's collections, its
    training (finished, epochs saved so far, or waiting), train samples, the validation L2 of
    its last saved epoch, training minutes and the checkpoint's sha256."""
    from map_sim.study.chain_status import chain_status as read_status
    from map_sim.study.recipe import window_note

    try:
        pin, rounds = read_status(out, shared_data)
    except (FileNotFoundError, ValueError) as exc:
        fail(one_line(str(exc)))
    v2x = f", v2x {pin['v2x']}" if "v2x" in pin else ""
    table = Table(title=f"{out}: {pin['recipe'].get('name', 'recipe')}, head {pin.get('driver')} (fusion {pin.get('fusion')}), "
                        f"{pin.get('scenario')}, training seed {pin.get('seed')}{v2x}")
    for column in ("round", "collections", "training", "train samples", "val L2 avg (m)", "train min", "sha256"):
        table.add_column(column, justify="left" if column in ("collections", "training") else "right")
    def fmt(value, spec: str) -> str:
        return "" if value is None else format(value, spec)

    for r in rounds:
        plan = f"{r.epochs} epoch{'s' if r.epochs != 1 else ''}, {'fine-tune' if r.fine_tune else 'from scratch'}"
        training = {"finished": f"finished ({plan})", "training": f"epoch {r.epochs_done} saved ({plan})",
                    "waiting": f"waiting ({plan})"}[r.state]
        collections = (", ".join(map(str, r.collections)) or "none") + window_note(r.train_on)
        table.add_row(str(r.round), escape(collections), training, fmt(r.train_samples, "d"),
                      fmt(r.val_l2_m, ".3f"), fmt(r.train_min, ".1f"), (r.sha256 or "")[:8])
    console.print(table)
    finished = sum(r.state == "finished" for r in rounds)
    minutes = sum(r.train_min or 0.0 for r in rounds)
    console.print(f"{finished} of {len(rounds)} rounds finished; {minutes:.0f} min of training so far", highlight=False)


@app.command()
def compare(
    run_a: Path = typer.Argument(..., help="A map-sim bench --out directory."),
    run_b: Path = typer.Argument(..., help="Another, of the same scenario's episodes."),
    out: Optional[Path] = typer.Option(None, help="Also write the comparison here as JSON."),
) -> None:
    """Compare two bench runs episode by episode on the seeds both ran: each 0/1 metric's
    discordant episodes with the exact McNemar p, each other metric's paired mean difference
    (B - A) with its 95 % t interval, terminations, and what differs in their configs."""
    import dataclasses

    from map_sim.compare import compare_runs
    from map_sim.results import EpisodeFileError

    try:
        c = compare_runs(run_a, run_b)
    except (FileNotFoundError, ValueError, EpisodeFileError) as exc:
        fail(one_line(str(exc)))
    console.print(f"A = {c.a} ({run_a}), B = {c.b} ({run_b}): {c.scenario}, {len(c.paired)} paired episodes"
                  + (f"; left out: {len(c.only_in_a)} only in A, {len(c.only_in_b)} only in B" if c.only_in_a or c.only_in_b else ""),
                  highlight=False)
    for key, a, b in c.config_diff:
        console.print(f"config.{key}: A {a!r}, B {b!r}", highlight=False)
    rates = Table("metric", "A", "B", "only A", "only B", "McNemar p", title="episodes scoring 1 (exact McNemar test)")
    for r in c.rates:
        rates.add_row(r.name, str(r.a), str(r.b), str(r.only_a), str(r.only_b), f"{r.p:.3g}")
    means = Table("metric", "A", "B", "B - A [95% CI]", "paired t p", title="per-episode means")
    for m in c.means:
        means.add_row(m.name, f"{m.mean_a:.3g}", f"{m.mean_b:.3g}", f"{m.diff:+.3g} [{m.ci95[0]:+.3g}, {m.ci95[1]:+.3g}]", f"{m.p:.3g}")
    ends = Table("termination", "A", "B", title="terminations")
    for kind, (a, b) in c.terminations.items():
        ends.add_row(kind, str(a), str(b))
    for table in (rates, means, ends):
        console.print(table)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(dataclasses.asdict(c), indent=2, default=str))
        console.print(f"comparison: {out}", highlight=False)


STUDY_PHASES = ("train", "closed", "open", "sensitivity", "report", "all", "plan")


def print_training_progress(suite, root: Path) -> None:
    """Where each of ``suite``'s chains stands in its training directory under ``root``."""
    from map_sim.study.runner import train_dir, training_progress

    chains = training_progress(suite, root)
    table = Table("head", "seed", "rounds", "train min", "collect min", "state", title=f"suite {suite.name}: the train phase in {train_dir(suite, root)}")
    for c in chains:
        table.add_row(c.head, str(c.seed), f"{c.rounds_done}/{c.rounds}", f"{c.train_s / 60:.0f}", f"{c.collect_s / 60:.0f}", c.state)
    console.print(table)
    done = sum(c.state == "finished" for c in chains)
    console.print(f"{done} of {len(chains)} chains finished, {sum(c.held_by is not None for c in chains)} being trained now",
                  highlight=False)


def print_study_plan(suite, workers: int) -> None:
    """The evaluation phases' work for ``suite`` and its estimated wall time on ``workers``."""
    from map_sim.study.budget import evaluation_work, wall_hours

    work = evaluation_work(suite)
    table = Table("phase", "family", "what", "rows", "episodes / sequences", "h on 1 worker",
                  title=f"suite {suite.name}: the evaluation phases from scratch (map_sim/study/budget.py costs)")
    for w in work:
        table.add_row(w.phase, w.family, w.what, str(w.rows), f"{w.units:,}", f"{w.seconds / 3600:.2f}")
    console.print(table)
    by_phase = {phase: wall_hours([w for w in work if w.phase == phase], workers) for phase in dict.fromkeys(w.phase for w in work)}
    console.print(f"estimated wall time on {workers} worker(s): {wall_hours(work, workers):.2f} h ("
                  + ", ".join(f"{phase} {hours:.2f} h" for phase, hours in by_phase.items()) + ")", highlight=False)


@app.command()
def study(
    suite: str = typer.Option("full", help="Suite (map_sim/study/suites.py): full | quick | v2x-full (the cooperative heads' three seeds, on the chains of full beside OUT) | v2x-shipped (the V2X sweep on the shipped weights) | shipped (map, map-occ and univ2x-head as shipped: closed and open loop, ego-status and map sweeps) | paper (the paper config against the small one, round 0 of the study's recipe)."),
    quick: bool = typer.Option(False, "--quick", help="The quick suite, a run of minutes (same as --suite quick)."),
    phase: str = typer.Option("all", help="train (heads by the suite's recipe) | closed | open | sensitivity (evaluation) | report | all | plan (where each training chain stands; the evaluation's episodes and estimated time; runs nothing)."),
    out: Optional[Path] = typer.Option(None, help="Results root (default runs/study/SUITE); rerun to resume."),
    report: Optional[Path] = typer.Option(None, help="Where STUDY.md goes (default OUT/STUDY.md), its figures beside it."),
    executor: Optional[str] = typer.Option(None, help=EXECUTOR_HELP),
    workers: Optional[int] = typer.Option(None, min=1, help=WORKERS_HELP),
    ray_address: Optional[str] = typer.Option(None, help="Connect to this Ray cluster (default: start a local Ray)."),
    retries: int = typer.Option(1, min=0, help="Reruns of an episode that raised, timed out or lost its worker."),
    threads: int = typer.Option(2, min=1, help="torch CPU threads of the training phase."),
    device: str = typer.Option("cpu", help=DEVICE_HELP + " The training phase only."),
) -> None:
    """Train the suite's heads, evaluate them and the baselines closed and open loop and under
    corrupted ego status and map perception, write STUDY.md.

    Every phase resumes: finished collections, epochs, episodes and open-loop scores are kept,
    and evaluation never trains (a missing checkpoint names the train phase)."""
    from map_sim.results import package_versions
    from map_sim.study import runner
    from map_sim.study.report import write_report
    from map_sim.study.suites import SUITES

    name = "quick" if quick else suite
    if name not in SUITES:
        fail(f"--suite: unknown suite {name!r}; valid: {', '.join(SUITES)}")
    if phase not in STUDY_PHASES:
        fail(f"--phase: unknown phase {phase!r}; valid: {', '.join(STUDY_PHASES)}")
    chosen = SUITES[name]
    root = out or Path("runs") / "study" / name
    if phase == "plan":
        if not chosen.shipped_weights:
            print_training_progress(chosen, root)
        print_study_plan(chosen, workers or 2)
        return
    phases = ("train", "closed", "open", "sensitivity", "report") if phase == "all" else (phase,)
    if "train" in phases:
        checked_device(device)
    root = check_out_dir(root, "--out")
    pool = open_executor(executor, workers, ray_address, None, chosen.episodes) if set(phases) - {"report"} else None
    try:
        with stop_on_sigterm():
            if "train" in phases:
                with recipe_progress() as callbacks:
                    runner.train_phase(chosen, root, pool, threads, retries, device=device, **callbacks)
            if "closed" in phases:
                with counter("closed loop") as tick:
                    runner.closed_phase(chosen, root, pool, retries, on_episode=tick)
            if "open" in phases:
                with counter("open loop") as tick:
                    runner.open_phase(chosen, root, pool, on_row=tick)
            if "sensitivity" in phases and chosen.sweeps:
                with counter("sensitivity") as tick:
                    runner.sensitivity_phase(chosen, root, pool, retries, on_episode=tick, on_row=tick)
            if "report" in phases:
                path = write_report(
                    chosen, report or root / "STUDY.md", runner.closed_results(chosen, root), runner.open_results(chosen, root),
                    [f"map-sim study --suite {name} --out {root}" + (f" --report {report}" if report else "")], package_versions(),
                    runner.sensitivity_results(chosen, root) if chosen.sweeps else None,
                    None if chosen.shipped_weights else runner.training_cost(chosen, root), runner.paired_results(chosen, root),
                )
                console.print(f"report: {path}", highlight=False)
    except KeyboardInterrupt:
        resumable_stop(root)
    except (FileNotFoundError, ValueError, RuntimeError) as exc:
        fail(one_line(str(exc)))
    finally:
        if pool is not None:
            pool.close()


@app.command("export-spd")
def export_spd(
    scenario: str = typer.Option("intersection", help="Scenario id or bare name."),
    episodes: int = typer.Option(5, min=1, help="Expert episodes to export, one sequence each."),
    seed: int = typer.Option(0, min=0, help="First episode seed."),
    out: Path = typer.Option(..., help="New SPD root directory."),
    executor: Optional[str] = typer.Option(None, help=EXECUTOR_HELP),
    workers: Optional[int] = typer.Option(None, min=1, help=WORKERS_HELP),
    ray_address: Optional[str] = typer.Option(None, help="Connect to this Ray cluster (default: start a local Ray)."),
    retries: int = typer.Option(1, min=0, help="Reruns of an episode that raised, timed out or lost its worker."),
    episode_timeout: Optional[float] = typer.Option(None, help="Seconds after which an episode is stopped and counted failed."),
) -> None:
    """Write expert simulator episodes as DAIR-V2X-Seq-SPD replays."""
    from map_sim.dair.export import EXPERT_PREDICTIONS, export_spd as run_export
    from map_sim.registry import UnknownNameError
    from map_sim.scenarios import get_scenario

    try:
        get_scenario(scenario)
    except UnknownNameError as exc:
        fail(f"--scenario: {exc}")
    if (out / "cooperative" / "data_info.json").exists():
        fail(f"--out: {out / 'cooperative/data_info.json'} exists: export into a new --out directory")
    check_out_dir(out, "--out")
    pool = open_executor(executor, workers, ray_address, episode_timeout, episodes)
    with progress_bar() as progress, stop_on_sigterm():
        task = progress.add_task(f"exporting {scenario}", total=episodes)
        try:
            info = run_export(scenario, episodes, seed, out, on_episode=lambda s: progress.advance(task),
                              executor=pool, retries=retries)
        except KeyboardInterrupt:
            progress.stop()
            err.print(f"interrupted: the sequences finished so far are written to {out}", highlight=False)
            raise typer.Exit(130)
        finally:
            pool.close()
    console.print(f"{info['frames']} frames in {len(info['sequences'])} sequences of {info['scenario']} -> {out}", highlight=False)
    console.print(f"the expert's driven future, as predictions: {out / EXPERT_PREDICTIONS}", highlight=False)
    for f in info["failed"]:
        err.print(f"failed: seed {f['seed']}: {f['reason']} (not exported)", highlight=False)
    if info["failed"]:
        raise typer.Exit(1)


@app.command("score-openloop")
def score_openloop(
    spd: Path = typer.Option(..., help="SPD root (vehicle-side/, cooperative/, maps/)."),
    split: Optional[Path] = typer.Option(None, help="Split file (JSON list, or an object with a 'val' list)."),
    official_val: bool = typer.Option(False, help="Score the official SPD val sequences (UniV2X split)."),
    sequences: Optional[list[str]] = typer.Option(None, help="Sequence ids to score (repeatable); default all."),
    predictions: Optional[Path] = typer.Option(None, help="JSON or NPZ: token -> 10 × 2 waypoints (LiDAR frame)."),
    policy: Optional[str] = typer.Option(None, help="Registered policy to run on the replays instead."),
    checkpoint: Optional[Path] = typer.Option(None, help="Weights for a learned --policy instead of the shipped ones."),
    ego_dt: str = typer.Option("actual", help="Ego status from the actual or the fixed 0.5 s interval."),
    out: Optional[Path] = typer.Option(None, help="Output directory (default runs/openloop/SPD-SOURCE); an existing result is refused."),
    overwrite: bool = typer.Option(False, help="Replace the results already in --out (summary.json, predictions.json)."),
    skip_bad: bool = typer.Option(False, help="Score what parses; list what was skipped and why."),
    allow_pickle: bool = typer.Option(False, help="Allow a UniV2X results.pkl (executes code from the file)."),
    record: Optional[Path] = typer.Option(None, help="Write one rerun .rrd per sequence into this directory."),
    v2x: str = typer.Option("none", "--v2x", help="--policy: what the roadside units of the root's infrastructure side send the ego (none | bev | boxes | map), over an ideal link."),
) -> None:
    """Open-loop L2 / collision / off-road and the challenge score, UniV2X parity."""
    from map_sim.dair.format import VAL_SEQUENCES, SpdFormatError
    from map_sim.dair.reader import read_spd, read_split
    from map_sim.dair.score import align_predictions, load_predictions, policy_predictions, write_predictions
    from map_sim.dair.targets import planning_targets
    from map_sim.metrics.open_loop import score_open_loop
    from map_sim.metrics.registry import METRIC_VERSION
    from map_sim.policy import policy_names
    from map_sim.results import package_versions

    if (predictions is None) == (policy is None):
        fail("give exactly one of --predictions FILE and --policy NAME")
    if policy is not None and policy not in policy_names():
        fail(f"--policy: unknown policy {policy!r}; valid: {', '.join(policy_names())}")
    if checkpoint is not None and policy is None:
        fail("--checkpoint needs --policy")
    from map_sim.dair.replay import REPLAY_OBSERVATION

    label = check_checkpoint(policy, checkpoint, "--checkpoint", REPLAY_OBSERVATION.channels) if policy is not None else None
    link = v2x_config(v2x)
    if link.active and policy is None:
        fail("--v2x needs --policy (predictions from a file saw no link)")
    if ego_dt not in ("actual", "fixed"):
        fail(f"--ego-dt must be actual or fixed, got {ego_dt!r}")
    out = out or Path("runs") / "openloop" / f"{spd.resolve().name}-{label or predictions.stem}"
    if (out / "summary.json").exists() and not overwrite:
        fail(f"--out: {out / 'summary.json'} exists; choose another --out or pass --overwrite")
    check_out_dir(out, "--out")
    if record is not None:
        check_out_dir(record, "--record")
    try:
        wanted = list(sequences or []) + (read_split(split) if split else []) + (list(VAL_SEQUENCES) if official_val else [])
        with progress_bar() as progress:
            reading = progress.add_task(f"reading {spd.name}", total=None)
            replays = read_spd(spd, wanted or None, skip_bad=skip_bad,
                               on_frame=lambda done, total: progress.update(reading, completed=done, total=total))
            building = progress.add_task("planning targets", total=None)
            infos, targets = planning_targets(replays, ego_dt,
                                              on_sample=lambda done, total: progress.update(building, completed=done, total=total))
            if not infos:
                fail(f"{spd}: no samples to score")
            if predictions is not None:
                pred = align_predictions(load_predictions(predictions, allow_pickle), infos, predictions)
                extra = {}
            else:
                task = progress.add_task(f"running {policy}", total=len(infos))
                pred, extra = policy_predictions(
                    replays, infos, policy, on_sample=lambda: progress.advance(task), checkpoint=checkpoint,
                    v2x=link if link.active else None,
                )
    except SpdFormatError as exc:
        fail(str(exc))
    result = score_open_loop(pred, targets)
    if not all(math.isfinite(v) for v in _numbers(result)):
        fail(f"{predictions or policy}: the scores are not finite numbers; nothing written")
    if policy is not None:
        write_predictions(out / "predictions.json", infos, pred)
    elif (out / "predictions.json").exists() and (out / "predictions.json").resolve() != predictions.resolve():
        (out / "predictions.json").unlink()  # never leave another run's predictions beside this summary
    source = {"policy": label} if policy else {"predictions": str(predictions)}
    if checkpoint is not None:  # only with --policy (checked above)
        source["checkpoint"] = str(checkpoint)
    if link.active:
        source["v2x"] = link.payload
        source["roadside_units"] = {seq: [u.sequence for u in units] for seq, units in sorted(replays.units.items())}
    summary = {
        "spd": str(spd),
        "sequences": sorted(replays.samples),
        "source": source,
        "ego_dt": ego_dt,
        **result,
        **extra,
        "skipped": replays.skipped,
        "metric_version": METRIC_VERSION,
        "versions": package_versions(),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    table = Table(title=f"open loop: {result['frames']} samples from {len(summary['sequences'])} sequences")
    for col in ("measure", "2.5s", "3.5s", "4.5s", "avg"):
        table.add_column(col, justify="right")
    for name, unit in (("l2", "m"), ("l2_avg_up_to", "m"), ("collision_rate", "%"), ("collision_rate_point", "%"), ("offroad_rate", "%")):
        table.add_row(f"{name} ({unit})", *(f"{result[name][k]:.3f}" for k in ("2.5s", "3.5s", "4.5s", "avg")))
    console.print(table)
    console.print(f"challenge score: {result['score']:.3f}", highlight=False)
    for line in replays.skipped:
        err.print(f"skipped: {line}", highlight=False)
    console.print(f"summary: {out / 'summary.json'}", highlight=False)
    if record is not None:
        from map_sim.dair.replay import replay_sequence
        from map_sim.record.rerun import record_replay

        start = 0
        with progress_bar() as progress:
            task = progress.add_task("recording", total=len(replays.samples))
            for seq in sorted(replays.samples):
                n = len(replays.samples[seq])
                context, worlds = replay_sequence(replays, seq)
                rows = slice(start, start + n)
                path = record_replay(
                    record / f"spd-{seq}.rrd", context, worlds, replays.samples[seq], pred[rows], targets.gt[rows],
                    targets.mask[rows], {"spd": str(spd), "sequence": seq, **summary["source"], "score": result["score"]},
                )
                start += n
                progress.advance(task)
                progress.console.print(f"recording: {path}", highlight=False)


def _numbers(tree: object):
    """Every number in a nested dict/list result."""
    if isinstance(tree, dict):
        for v in tree.values():
            yield from _numbers(v)
    elif isinstance(tree, (list, tuple)):
        for v in tree:
            yield from _numbers(v)
    elif isinstance(tree, (int, float)) and not isinstance(tree, bool):
        yield float(tree)


@app.command()
def play(
    file: Path = typer.Argument(..., help="A .rrd recording."),
    summary: bool = typer.Option(False, "--summary", help="Print what the file holds; no viewer."),
) -> None:
    """Open a recording in the rerun viewer, or summarise it."""
    if not file.exists():
        fail(f"{file}: no such recording")
    if summary:
        from map_sim.record.rerun import summarize

        try:
            info = summarize(file)
        except Exception as exc:  # rerun raises its own types for non-rrd input
            fail(f"{file}: not a rerun recording ({exc})")
        table = Table("entity", "rows", title=f"{file}: {info['frames']} frames, sim_time {info['time_range_s']}")
        for entity, rows in info["entities"].items():
            table.add_row(entity, str(rows))
        console.print(table)
        return
    import os
    import shutil
    import subprocess

    viewer = shutil.which("rerun")
    if viewer is None:
        fail("the rerun viewer is not on PATH; install rerun-sdk (pip) or open the file at app.rerun.io")
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY") or sys.platform == "darwin"):
        fail(f"no display to open a viewer here; copy {file} to a machine with one and run: rerun {file}  "
             f"(or: map-sim play --summary {file})")
    raise typer.Exit(subprocess.call([viewer, str(file)]))


@app.command()
def scenarios() -> None:
    """List registered scenarios."""
    from map_sim.scenarios import get_scenario, scenario_ids

    table = Table("id", "backend", "time limit (s)", "description")
    splits = Table("id", "split", "episodes", "seeds", "maps", title="splits: (map, seed) episodes; test maps are never trained on")
    for sid in scenario_ids():
        s = get_scenario(sid)
        replay = "spd_root" in s.options  # episodes and maps are the --spd root's sequences
        table.add_row(sid, s.backend, "the log's + 1" if replay else f"{s.duration_s:g}", s.description)
        for sp in s.splits:
            seeds = ", ".join(f"{r.start}–{r.stop - 1}" for r in sp.seeds)
            maps = "the fixed road" if sp.maps is None else f"{sp.maps.start}–{sp.maps.stop - 1}"
            if replay:
                maps = "splits.json"  # each sequence's split is its root's splits.json
            splits.add_row(sid, sp.name, "sequences" if replay else str(sp.size), seeds, maps)
    console.print(table)
    console.print(splits)


@app.command()
def policies() -> None:
    """List registered policies."""
    from map_sim.policy import GROUP, policy_names
    from map_sim.registry import load_entry_point

    table = Table("name", "privileged", "class", "shipped weights")
    for name in policy_names():
        cls = load_entry_point(GROUP, name)  # the class only: listing loads no checkpoint
        privileged = getattr(cls, "needs_privileged", None)
        table.add_row(name, {True: "yes", False: "no"}.get(privileged, "?"), f"{cls.__module__}.{cls.__qualname__}",
                      getattr(cls, "shipped_recipe", "-"))
    console.print(table)


def main(argv: list[str] | None = None) -> int:
    """The console script: like ``app()``, but a usage error (an unknown flag, a value of the
    wrong type or out of range) is one ``error:`` line naming the flag, like every other
    error, instead of click's usage box; ``--help`` and no arguments still print the help."""
    usage_errors, aborts = _click_exceptions()
    try:
        code = app(args=argv, standalone_mode=False, prog_name="map-sim")
    except usage_errors as exc:
        if not exc.format_message():  # no arguments: the help was printed
            return exc.exit_code
        command = exc.ctx.command_path if exc.ctx is not None else "map-sim"
        err.print(f"[bold red]error:[/] {escape(one_line(exc.format_message()))} (see: {command} --help)",
                  highlight=False, soft_wrap=True)
        return 2
    except aborts:
        err.print("interrupted", highlight=False)
        return 130
    return code if isinstance(code, int) else 0


def _click_exceptions() -> tuple[tuple[type, ...], tuple[type, ...]]:
    """(UsageError, Abort) classes of the click typer runs on: newer typers vendor click as
    ``typer._click``, older ones use click itself."""
    import importlib

    usage, abort = [], [typer.Abort]
    for name in ("typer._click.exceptions", "click.exceptions"):
        try:
            module = importlib.import_module(name)
        except ImportError:
            continue
        usage.append(module.UsageError)
        abort.append(getattr(module, "Abort", typer.Abort))
    return tuple(usage), tuple(abort)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
