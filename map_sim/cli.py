"""The ``map-sim`` command line."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

app = typer.Typer(add_completion=False, no_args_is_help=True, help="Closed- and open-loop benchmarks for driving planners.")
console = Console()
err = Console(stderr=True)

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


def fail(message: str, code: int = 2) -> None:
    err.print(f"[bold red]error:[/] {message}", highlight=False)
    raise typer.Exit(code)


def default_policy() -> str:
    """The MAP planner when installed, else the expert."""
    from map_sim.policy import policy_names

    return "map" if "map" in policy_names() else "expert"


@app.command()
def bench(
    scenario: str = typer.Option("intersection", help="Scenario id or bare name (newest version)."),
    policy: Optional[str] = typer.Option(None, help="Registered policy (default: map if installed, else expert)."),
    episodes: int = typer.Option(20, min=1, help="Number of episodes (seeds seed … seed+N-1)."),
    seed: int = typer.Option(0, min=0, help="First episode seed."),
    out: Optional[Path] = typer.Option(None, help="Output directory (default runs/bench/SCENARIO/POLICY)."),
    calibrate: bool = typer.Option(True, help="Also run the expert and constant-velocity baselines on the same seeds."),
    on_collision: str = typer.Option("end", help="What a collision does to the episode: end | continue."),
    sim_hz: int = typer.Option(10, min=1, help="Simulator rate (Hz)."),
    plan_hz: float = typer.Option(2.0, min=0.01, help="Planner rate (Hz); sim_hz must be a whole multiple."),
    time_limit: Optional[float] = typer.Option(None, min=0.1, help="Episode time limit (s); default: the scenario's."),
) -> None:
    """Run POLICY closed loop on SCENARIO and write summary.json and episodes.jsonl."""
    from map_sim.bench import CALIBRATION_POLICIES, run_bench
    from map_sim.policy import policy_names
    from map_sim.registry import UnknownNameError
    from map_sim.results import EpisodeFileError
    from map_sim.rollout import RunConfig
    from map_sim.scenarios import get_scenario

    try:
        spec = get_scenario(scenario)
        config = RunConfig(
            sim_hz=sim_hz, plan_hz=plan_hz, on_collision=on_collision, time_limit_s=time_limit
        )
    except UnknownNameError as exc:
        fail(f"--scenario: {exc}")
    except ValueError as exc:
        fail(str(exc).replace("on_collision", "--on-collision").replace("plan_hz", "--plan-hz").replace("sim_hz", "--sim-hz"))
    policy = policy or default_policy()
    if policy not in policy_names():
        fail(f"--policy: unknown policy {policy!r}; valid: {', '.join(policy_names())}")
    root = out or Path("runs") / "bench" / spec.id / policy
    runs = [(policy, root)]
    if calibrate:
        runs += [(p, root / "calibration" / p) for p in CALIBRATION_POLICIES if p != policy]

    summaries = {}
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=console, transient=False) as progress:
        for name, directory in runs:
            task = progress.add_task(f"{name:>18} on {spec.id}", total=episodes)
            try:
                summaries[name] = run_bench(
                    spec.id, name, episodes, seed, directory, config, on_episode=lambda r: progress.advance(task)
                )
            except EpisodeFileError as exc:
                fail(f"--out: {exc}")
    console.print(result_table(spec.id, episodes, seed, summaries))
    for name, directory in runs:
        console.print(f"{name}: {directory / 'summary.json'}", highlight=False)


def result_table(scenario: str, episodes: int, seed: int, summaries: dict[str, dict]) -> Table:
    table = Table(title=f"{scenario}: {episodes} episodes from seed {seed} (mean [95% CI])")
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


@app.command()
def collect(
    scenario: str = typer.Option("intersection", help="Scenario id or bare name."),
    episodes: int = typer.Option(100, min=1, help="Number of expert episodes."),
    seed: int = typer.Option(0, min=0, help="First episode seed."),
    out: Path = typer.Option(..., help="New directory for the dataset."),
) -> None:
    """Record expert rollouts as training samples (see map_sim/dataset.py for the format)."""
    from map_sim.dataset import collect as run_collect
    from map_sim.registry import UnknownNameError

    total = 0
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=console) as progress:
        task = progress.add_task(f"collecting {scenario}", total=episodes)

        def advance(_seed: int, n: int) -> None:
            nonlocal total
            total += n
            progress.advance(task)

        try:
            meta = run_collect(scenario, episodes, seed, out, on_episode=advance)
        except UnknownNameError as exc:
            fail(f"--scenario: {exc}")
        except FileExistsError as exc:
            fail(f"--out: {exc}")
    console.print(f"{total} samples from {len(meta['seeds'])} episodes of {meta['scenario']} in {out}", highlight=False)


@app.command()
def train(
    data: Path = typer.Option(..., help="Directory written by map-sim collect."),
    config: str = typer.Option("small", help="Model config: small | paper."),
    out: Path = typer.Option(..., help="Checkpoint to write (safetensors), rewritten every epoch."),
    fusion: str = typer.Option("adaptive", help="adaptive (MAP) | no_pom | no_ep | univ2x."),
    epochs: int = typer.Option(12, min=1),
    batch_size: int = typer.Option(32, min=1),
    lr: float = typer.Option(1e-3, min=1e-7),
    seed: int = typer.Option(0, min=0),
    threads: int = typer.Option(2, min=1, help="torch CPU threads."),
    resume: bool = typer.Option(False, help="Continue from --out and its .state.pt."),
    trainer: str = typer.Option("map", help="Registered trainer (map_sim.trainers entry point)."),
) -> None:
    """Train a planner on collected samples, printing validation L2 and map IoU per epoch."""
    from map_sim.registry import UnknownNameError, load_entry_point

    try:
        run_training = load_entry_point("map_sim.trainers", trainer)
    except UnknownNameError as exc:
        fail(f"--trainer: {exc}")
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), TextColumn("{task.fields[loss]}"))
    with Progress(*columns, console=console) as progress:
        task = progress.add_task("training", total=None, loss="")

        def on_step(epoch: int, step: int, loss: float) -> None:
            progress.update(task, description=f"epoch {epoch + 1}/{epochs}", advance=1, loss=f"loss {loss:.3f}")

        def on_epoch(epoch: int, record: dict) -> None:
            progress.console.print(
                f"epoch {epoch}: train loss {record['train_loss']:.3f}  val L2 avg {record['l2_avg_m']:.3f} m "
                f"(@3 s {record['l2_at_s']['3.0']:.2f} m)  map mIoU {record['map_miou']:.3f}  "
                f"[{record['elapsed_s'] / 60:.1f} min]",
                highlight=False,
            )

        try:
            run_training(
                data, config, out, fusion=fusion, epochs=epochs, batch_size=batch_size, lr=lr, seed=seed,
                threads=threads, resume=resume, on_step=on_step, on_epoch=on_epoch,
            )
        except (FileNotFoundError, ValueError) as exc:
            fail(str(exc))
    console.print(f"checkpoint: {out}", highlight=False)


@app.command()
def scenarios() -> None:
    """List registered scenarios."""
    from map_sim.scenarios import get_scenario, scenario_ids

    table = Table("id", "backend", "time limit (s)", "description")
    for sid in scenario_ids():
        s = get_scenario(sid)
        table.add_row(sid, s.backend, f"{s.duration_s:g}", s.description)
    console.print(table)


@app.command()
def policies() -> None:
    """List registered policies."""
    from map_sim.policy import make_policy, policy_names

    table = Table("name", "privileged", "class")
    for name in policy_names():
        p = make_policy(name)
        table.add_row(name, "yes" if p.needs_privileged else "no", f"{type(p).__module__}.{type(p).__qualname__}")
    console.print(table)


def main() -> None:  # pragma: no cover - console-script shim
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
