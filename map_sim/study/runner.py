"""The study's phases (``map-sim study``), each resumable and runnable on its own.

``train``: every head of the suite by its recipe, once per training seed, into
``ROOT/train/<head>/seed<k>/`` (the expert's round-0 data once, in ``ROOT/train/expert-data``).
``closed``: every baseline and every trained checkpoint on the suite's test episodes of each
family, into ``ROOT/closed/<family>/<policy>[/seed<k>]`` (``bench.run_bench``: episodes already
written are kept), with every planner call traced (MAP's α by command and speed). ``open``: the expert's test episodes of each family exported once as SPD
replays (``ROOT/open/<family>/spd``), and every checkpoint and baseline scored open loop on
them (``ROOT/open/<family>/<policy>[/seed<k>].json``). Evaluation never trains: a missing
checkpoint is an error naming the train phase.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Callable

from map_sim.study.recipe import COMPLETE, run_recipe
from map_sim.study.suites import HEADS, Suite

def head_dir(root: Path, head: str, seed: int) -> Path:
    return Path(root) / "train" / head / f"seed{seed}"


def head_checkpoint(suite: Suite, root: Path, head: str, seed: int) -> Path:
    return head_dir(root, head, seed) / f"round{len(suite.recipe.rounds) - 1}.safetensors"


def train_phase(suite: Suite, root: Path, executor=None, threads: int = 2, retries: int = 1,
                on_event: Callable[[str], None] | None = None, on_episode: Callable | None = None,
                on_epoch: Callable | None = None) -> dict[tuple[str, int], Path]:
    """Train (or resume, or keep) every head × training seed; their final checkpoints.
    ``on_event`` gets a line per head and seed and per recipe step."""
    say = on_event or (lambda line: None)
    done = {}
    for head in suite.heads:
        for seed in suite.training_seeds:
            workdir = head_dir(root, head, seed)
            say(f"{head} seed {seed}: {suite.recipe.name} in {workdir}")
            done[(head, seed)] = run_recipe(
                suite.recipe, workdir, suite.train_scenario, HEADS[head].fusion, head, seed=seed, executor=executor,
                retries=retries, threads=threads, shared_data=Path(root) / "train" / "expert-data",
                on_event=lambda e: say(f"  {e}"), on_episode=on_episode, on_epoch=on_epoch,
            )
    return done


def trained(suite: Suite, root: Path) -> dict[tuple[str, int], Path]:
    """Every head × seed's final checkpoint; FileNotFoundError naming the first one missing."""
    out = {}
    for head in suite.heads:
        for seed in suite.training_seeds:
            path = head_checkpoint(suite, root, head, seed)
            if not path.exists():
                raise FileNotFoundError(f"{path}: {head} seed {seed} is not trained; run the train phase first "
                                        f"(map-sim study --suite {suite.name} --phase train)")
            out[(head, seed)] = path
    return out


def evaluated_policies(suite: Suite, root: Path) -> list[tuple[str, int | None, Path | None]]:
    """(policy, training seed or None, checkpoint or None) of every row the study scores."""
    rows = [(b, None, None) for b in suite.baselines]
    rows += [(head, seed, path) for (head, seed), path in trained(suite, root).items()]
    return rows


def _row_dir(base: Path, policy: str, seed: int | None) -> Path:
    return base / policy if seed is None else base / policy / f"seed{seed}"


def closed_phase(suite: Suite, root: Path, executor, retries: int = 1, on_episode: Callable | None = None,
                 families: tuple[str, ...] | None = None) -> dict[str, dict[str, dict]]:
    """Closed loop: ``{family: {row label: summary}}`` (row label: policy or policy/seed<k>)."""
    from map_sim.bench import BenchRun, run_bench
    from map_sim.runs import PolicyRecipe

    rows = evaluated_policies(suite, root)
    out = {}
    for family in families or suite.families:
        base = Path(root) / "closed" / family
        runs = [BenchRun(PolicyRecipe.of(p, ckpt), _row_dir(base, p, seed)) for p, seed, ckpt in rows]
        labels = [r.policy.label for r in runs]
        if len(set(labels)) != len(labels):
            raise ValueError(f"two rows of suite {suite.name} load the same weights: {labels}")
        summaries = run_bench(family, runs, suite.episodes, None, executor, split="test", retries=retries, trace_planner=True,
                              on_episode=on_episode and (lambda label, record, f=family: on_episode(f, label, record)))
        out[family] = {_label(p, seed): summaries[run.policy.label] for (p, seed, _), run in zip(rows, runs)}
    return out


def _label(policy: str, seed: int | None) -> str:
    return policy if seed is None else f"{policy}/seed{seed}"


OPEN_LOOP_BASELINES = ("constant-velocity",)  # the expert's own export is its open-loop answer (L2 0)


def open_phase(suite: Suite, root: Path, executor=None, on_row: Callable | None = None,
               families: tuple[str, ...] | None = None) -> dict[str, dict[str, dict]]:
    """Open loop: ``{family: {row label: result}}``, each row's result also written to disk
    with the checkpoint's hash; a result already there for the same weights is kept."""
    from map_sim.dair.export import export_spd
    from map_sim.dair.side_by_side import open_loop_result
    from map_sim.policy import file_sha256
    from map_sim.scenarios import get_scenario

    rows = [r for r in evaluated_policies(suite, root) if r[1] is not None or r[0] in OPEN_LOOP_BASELINES]
    out = {}
    for family in families or suite.families:
        base = Path(root) / "open" / family
        spd = base / "spd"
        if not (spd / COMPLETE).exists():
            if spd.exists():
                shutil.rmtree(spd)
            first = get_scenario(family).split_seeds("test", None, suite.openloop_episodes)[0]
            info = export_spd(family, suite.openloop_episodes, first, spd, executor=executor)
            if info["failed"]:
                raise RuntimeError(f"{spd}: exporting seed {info['failed'][0]['seed']} failed: {info['failed'][0]['reason']}")
            (spd / COMPLETE).write_text(json.dumps({"scenario": family, "first_seed": first, "sequences": info["sequences"]}))
        sequences = json.loads((spd / COMPLETE).read_text())["sequences"]
        out[family] = {}
        for policy, seed, ckpt in rows:
            path = _row_dir(base, policy, seed).with_suffix(".json")
            sha = file_sha256(ckpt) if ckpt else None
            if path.exists() and json.loads(path.read_text()).get("checkpoint_sha256") == sha:
                result = json.loads(path.read_text())
            else:
                result = {"policy": policy, "checkpoint": str(ckpt) if ckpt else None, "checkpoint_sha256": sha,
                          **open_loop_result(spd, sequences, policy, ckpt)}
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(json.dumps(result, indent=2))
            out[family][_label(policy, seed)] = result
            if on_row:
                on_row(family, _label(policy, seed))
    return out


def closed_results(suite: Suite, root: Path) -> dict[str, dict[str, dict]]:
    """The closed phase's summaries as on disk, for a report without rerunning anything."""
    out: dict[str, dict[str, dict]] = {}
    for family in suite.families:
        for policy, seed, _ in evaluated_policies(suite, root):
            path = _row_dir(Path(root) / "closed" / family, policy, seed) / "summary.json"
            if not path.exists():
                raise FileNotFoundError(f"{path}: not evaluated; run the closed phase first (map-sim study --suite "
                                        f"{suite.name} --phase closed)")
            out.setdefault(family, {})[_label(policy, seed)] = json.loads(path.read_text())
    return out


def open_results(suite: Suite, root: Path) -> dict[str, dict[str, dict]]:
    """The open phase's results as on disk."""
    out: dict[str, dict[str, dict]] = {}
    for family in suite.families:
        for policy, seed, _ in evaluated_policies(suite, root):
            if seed is None and policy not in OPEN_LOOP_BASELINES:
                continue
            path = _row_dir(Path(root) / "open" / family, policy, seed).with_suffix(".json")
            if not path.exists():
                raise FileNotFoundError(f"{path}: not scored; run the open phase first (map-sim study --suite "
                                        f"{suite.name} --phase open)")
            out.setdefault(family, {})[_label(policy, seed)] = json.loads(path.read_text())
    return out
