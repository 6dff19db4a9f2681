"""The study's phases (``map-sim study``), each resumable and runnable on its own.

``train``: every head of the suite by its recipe, once per training seed, into
``ROOT/train/<head>/seed<k>/`` (the expert's round-0 data once, in ``ROOT/train/expert-data``;
for a suite that ``trains_with`` another, that one's ``ROOT/../<other>/train``).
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
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable

from map_sim.bench import pooled_summary
from map_sim.results import read_episodes
from map_sim.study.lock import WorkdirBusy, held_by
from map_sim.study.recipe import COMPLETE, recorded_seconds, run_recipe
from map_sim.study.suites import HEADS, POOLED, REPLAY_SCENARIO, Suite, replayed_family, twin_of

if TYPE_CHECKING:
    from map_sim.compare import RunComparison


def train_dir(suite: Suite, root: Path) -> Path:
    """Where ``suite``'s chains are for results root ``root``: ``root/train``, or for a suite
    that trains with another the other's beside it (``root/../<other>/train``, so the default
    ``runs/study/<suite>`` roots find each other)."""
    return (Path(root).parent / suite.trains_with if suite.trains_with else Path(root)) / "train"


def head_dir(train: Path, head: str, seed: int) -> Path:
    """A chain's working directory in the training directory ``train`` (``train_dir``)."""
    return Path(train) / head / f"seed{seed}"


def head_checkpoint(suite: Suite, root: Path, head: str, seed: int) -> Path:
    """The final checkpoint of ``head``'s training ``seed``; a shipped-weights suite's: the file
    the head ships (FileNotFoundError where it ships none)."""
    if suite.shipped_weights:
        from map_sim.policy import GROUP
        from map_sim.registry import load_entry_point

        try:
            return load_entry_point(GROUP, head).shipped_weights()  # the head's package, reached as a policy
        except FileNotFoundError:
            raise FileNotFoundError(f"suite {suite.name} drives the shipped weights, and {head} ships none yet "
                                    f"(policies/map/checkpoints/MODEL_CARD.md)") from None
    return head_dir(train_dir(suite, root), head, seed) / f"round{len(suite.recipe_of(head).rounds) - 1}.safetensors"


def train_phase(suite: Suite, root: Path, executor=None, threads: int = 2, retries: int = 1,
                on_event: Callable[[str], None] | None = None, on_episode: Callable | None = None,
                on_epoch: Callable | None = None, device: str = "cpu") -> dict[tuple[str, int], Path]:
    """Train (or resume, or keep) every head × training seed; their final checkpoints.
    ``on_event`` gets a line per head and seed and per recipe step. A chain another process is
    training (``map_sim.study.lock``) is skipped and left out of the result, so the same
    command started twice trains two chains at a time."""
    say = on_event or (lambda line: None)
    if suite.shipped_weights:
        say(f"suite {suite.name} drives the shipped weights: nothing to train")
        return trained(suite, root)
    done, train = {}, train_dir(suite, root)
    for head in suite.heads:
        for seed in suite.training_seeds:
            workdir = head_dir(train, head, seed)
            recipe = suite.recipe_of(head)
            say(f"{head} seed {seed}: {recipe.name} in {workdir}")
            try:
                done[(head, seed)] = run_recipe(
                    recipe, workdir, suite.train_scenario, HEADS[head].fusion, head, seed=seed, executor=executor,
                    retries=retries, threads=threads, device=device, shared_data=train / "expert-data", v2x=HEADS[head].v2x,
                    on_event=lambda e: say(f"  {e}"), on_episode=on_episode, on_epoch=on_epoch,
                )
            except WorkdirBusy as busy:  # a second `study --phase train` shares the work this way
                say(f"  skipped: {busy}")
    return done


def training_cost(suite: Suite, root: Path) -> dict[str, dict]:
    """What the train phase cost on disk: ``{head: {seed: {"train_s", "collect_s", "rounds",
    "unknown"}}}`` with the seconds of every finished round's training (its ``COMPLETE``
    marker) and of every collection in the head's working directory (``meta.json``), and
    ``"expert-data"``: ``{"collect_s", "unknown"}`` for round 0's expert episodes, collected
    once for all heads. ``unknown`` counts the rounds and collections whose time was not kept."""
    out: dict[str, dict] = {}
    train = train_dir(suite, root)
    shared = sorted((train / "expert-data").glob(f"*/{COMPLETE}"))
    times = [recorded_seconds(done.parent / "meta.json", "elapsed_s") for done in shared]
    out["expert-data"] = {"collect_s": sum(t for t in times if t is not None), "unknown": times.count(None)}
    for head in suite.heads:
        for seed in suite.training_seeds:
            workdir = head_dir(train, head, seed)
            rounds = [recorded_seconds(done, "train_s") for done in sorted(workdir.glob(f"round*.safetensors.{COMPLETE}"))]
            collected = [recorded_seconds(done.parent / "meta.json", "elapsed_s") for done in sorted((workdir / "data").glob(f"*/{COMPLETE}"))]
            out.setdefault(head, {})[seed] = {
                "train_s": sum(t for t in rounds if t is not None), "collect_s": sum(t for t in collected if t is not None),
                "rounds": len(rounds), "unknown": (rounds + collected).count(None)}
    return out


@dataclass(frozen=True)
class ChainProgress:
    """Where one head × training seed's chain stands: ``rounds_done`` of ``rounds`` marked
    finished, the seconds of training and collection they kept (``training_cost``), and
    ``held_by``, the pid of the process training it now (None: none is)."""

    head: str
    seed: int
    rounds_done: int
    rounds: int
    train_s: float
    collect_s: float
    held_by: str | None

    @property
    def state(self) -> str:
        if self.held_by is not None:
            return f"training now (pid {self.held_by})"
        return "finished" if self.rounds_done == self.rounds else "started" if self.rounds_done else "not started"


def training_progress(suite: Suite, root: Path) -> list[ChainProgress]:
    """Every chain of ``suite``'s train phase as it stands on disk (``map-sim study --phase plan``)."""
    cost, train = training_cost(suite, root), train_dir(suite, root)
    return [ChainProgress(head, seed, c["rounds"], len(suite.recipe_of(head).rounds), c["train_s"], c["collect_s"],
                          held_by(head_dir(train, head, seed)))
            for head in suite.heads for seed, c in cost[head].items()]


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
    paths = trained(suite, root)
    return [(policy, seed, paths.get((policy, seed))) for policy, seed in suite.rows()]


def family_rows(suite: Suite, root: Path, family: str) -> list[tuple[str, int | None, Path | None]]:
    """The rows the closed phase drives on ``family`` (``Suite.drives``)."""
    return [r for r in evaluated_policies(suite, root) if suite.drives(family, r[0])]


def _row_dir(base: Path, policy: str, seed: int | None) -> Path:
    return base / policy if seed is None else base / policy / f"seed{seed}"


def closed_phase(suite: Suite, root: Path, executor, retries: int = 1, on_episode: Callable | None = None,
                 families: tuple[str, ...] | None = None) -> dict[str, dict[str, dict]]:
    """Closed loop: ``{family: {row label: summary}}`` (row label: policy or policy/seed<k>)."""
    from map_sim.bench import BenchRun, run_bench
    from map_sim.config_overrides import apply_overrides
    from map_sim.rollout import RunConfig
    from map_sim.runs import PolicyRecipe

    out = {}
    for family in families or suite.families:
        rows = family_rows(suite, root, family)
        base = Path(root) / "closed" / family
        runs = [BenchRun(PolicyRecipe.of(p, ckpt), _row_dir(base, p, seed), suite.share_of(seed)) for p, seed, ckpt in rows]
        labels = [r.policy.label for r in runs]
        if len(set(labels)) != len(labels):
            raise ValueError(f"two rows of suite {suite.name} load the same weights: {labels}")
        scenario, episodes, options = family, suite.episodes, None
        source = replayed_family(family)
        if source is not None:  # the open phase's export of the source family, replayed
            spd, sequences = exported_spd(suite, root, source, executor)
            scenario, episodes, options = REPLAY_SCENARIO, len(sequences), {"spd_root": str(spd.resolve())}
        out[family] = {}
        by_label = dict(zip(labels, rows))
        for payload, group in _payload_groups(rows).items():  # a cooperative head over its ideal link
            config = apply_overrides(RunConfig(), [f"observation.v2x.payload={payload}"] if payload != "none" else [])
            chosen = [run for run in runs if by_label[run.policy.label] in group]
            summaries = run_bench(scenario, chosen, episodes, None, executor, config, split="test", retries=retries,
                                  trace_planner=True, scenario_options=options,
                                  on_episode=on_episode and (lambda label, record, f=family: on_episode(f, label, record)))
            out[family].update({_label(*by_label[run.policy.label][:2]): summaries[run.policy.label] for run in chosen})
    return out


def _label(policy: str, seed: int | None) -> str:
    return policy if seed is None else f"{policy}/seed{seed}"


def exported_spd(suite: Suite, root: Path, family: str, executor=None) -> tuple[Path, list[str]]:
    """The expert's first ``openloop_episodes`` test episodes of ``family`` as an SPD root
    (``ROOT/open/<family>/spd``, exported once) and its sequence ids."""
    from map_sim.dair.export import export_spd
    from map_sim.scenarios import get_scenario

    spd = Path(root) / "open" / family / "spd"
    if not (spd / COMPLETE).exists():
        if spd.exists():
            shutil.rmtree(spd)
        first = get_scenario(family).split_seeds("test", None, suite.openloop_episodes)[0]
        info = export_spd(family, suite.openloop_episodes, first, spd, executor=executor)
        if info["failed"]:
            raise RuntimeError(f"{spd}: exporting seed {info['failed'][0]['seed']} failed: {info['failed'][0]['reason']}")
        (spd / COMPLETE).write_text(json.dumps({"scenario": family, "first_seed": first, "sequences": info["sequences"]}))
    return spd, json.loads((spd / COMPLETE).read_text())["sequences"]


def scored_open_loop(items: list[tuple[str, Path, str, Path | None, object]], spd: Path, sequences: list[str],
                     executor=None, retries: int = 1, on_row: Callable[[str], None] | None = None) -> list[dict]:
    """The open-loop results of ``items`` (row label, path, policy, checkpoint or None, run
    config or None) on ``sequences`` of ``spd``, in order: each read back from its path where it was
    scored with the same weights and settings, the rest scored as ``OpenLoopJob``s on
    ``executor`` (default: in this process) and each written as it comes back (ego status as
    the config's observation corrupts it; a cooperative head hears the replays' roadside units
    over an ideal link). ``on_row`` gets each row's label as its result is ready."""
    from map_sim.policy import file_sha256
    from map_sim.results import config_dict
    from map_sim.runs import OpenLoopJob, PolicyRecipe, run_jobs
    from map_sim.runs.executors import LocalExecutor

    results, todo = {}, []
    for label, path, policy, ckpt, config in items:
        observation = config.observation if config is not None else None
        settings = {"ego_status": config_dict(observation.ego_status)} if observation else {}
        payload = HEADS[policy].v2x if policy in HEADS else "none"
        if payload != "none":
            settings["v2x"] = payload
        sha = file_sha256(ckpt) if ckpt else None
        found = json.loads(path.read_text()) if path.exists() else {}
        if found.get("checkpoint_sha256") == sha and found.get("settings", {}) == settings and "policy" in found:
            results[path] = found
            if on_row:
                on_row(label)
            continue
        job = OpenLoopJob(str(spd), tuple(sequences), PolicyRecipe.of(policy, ckpt), observation and observation.ego_status, payload)
        todo.append((label, path, job, {"policy": policy, "checkpoint": str(ckpt) if ckpt else None, "checkpoint_sha256": sha,
                                 "settings": settings}))
    owned = executor is None
    executor = executor or LocalExecutor()
    try:
        for (label, path, job, head), outcome in zip(todo, run_jobs([job for *_, job, _ in todo], executor, retries)):
            if not outcome.ok:
                raise RuntimeError(f"{path}: scoring {head['policy']} open loop failed: {outcome.failure}")
            results[path] = {**head, **outcome.record}
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(results[path], indent=2))
            if on_row:
                on_row(label)
    finally:
        if owned:
            executor.close()
    return [results[path] for _, path, *_ in items]


def _open_rows(suite: Suite, root: Path, family: str) -> list[tuple[str, int | None, Path | None]]:
    return [r for r in family_rows(suite, root, family) if suite.scored_open_loop(r[0], r[1])]


def open_families(families: tuple[str, ...]) -> tuple[str, ...]:
    """The families scored open loop: a replay family's open loop is its source's."""
    return tuple(f for f in families if replayed_family(f) is None)


def open_phase(suite: Suite, root: Path, executor=None, on_row: Callable | None = None,
               families: tuple[str, ...] | None = None) -> dict[str, dict[str, dict]]:
    """Open loop: ``{family: {row label: result}}``, scored on ``executor``'s workers, each
    row's result also written to disk with the checkpoint's hash; a result already there for
    the same weights is kept."""
    out = {}
    for family in open_families(families or suite.families):
        spd, sequences = exported_spd(suite, root, family, executor)
        base = Path(root) / "open" / family
        rows = _open_rows(suite, root, family)
        results = scored_open_loop([(_label(p, seed), _row_dir(base, p, seed).with_suffix(".json"), p, ckpt, None)
                                    for p, seed, ckpt in rows],
                                   spd, sequences, executor, on_row=on_row and (lambda label: on_row(family, label)))
        out[family] = {_label(p, seed): result for (p, seed, _), result in zip(rows, results)}
    return out


def _swept_rows(suite: Suite, root: Path, sweep) -> list[tuple[str, int | None, Path | None]]:
    """The rows ``sweep`` runs closed loop (``Suite.swept``)."""
    return [r for r in evaluated_policies(suite, root) if suite.swept(sweep, r[0], r[1])]


def _swept_open_rows(suite: Suite, root: Path, sweep) -> list[tuple[str, int | None, Path | None]]:
    return [r for r in _open_rows(suite, root, suite.sweep_family) if suite.swept(sweep, r[0], r[1])]


def _payload_groups(rows: list) -> dict[str, list]:
    """Rows by the V2X payload their policy receives (``"none"`` for all but cooperative heads)."""
    groups: dict[str, list] = {}
    for row in rows:
        groups.setdefault(HEADS[row[0]].v2x if row[0] in HEADS else "none", []).append(row)
    return groups


def sweep_dir(root: Path, family: str, sweep, level: str) -> Path:
    """Where ``sweep``'s ``level`` runs: ``ROOT/sensitivity/<family>/<sweep>/<level>``, but one
    ``…/unperturbed`` for the level of every sweep that leaves the run config at its default."""
    return Path(root) / "sensitivity" / family / sweep.run_name(level)


def sensitivity_phase(suite: Suite, root: Path, executor, retries: int = 1, on_episode: Callable | None = None,
                      on_row: Callable | None = None) -> dict[str, dict[str, dict]]:
    """Every sweep of the suite at each level: closed loop for every row but the expert
    (``sweep_dir``/<policy>[/seed<k>], planner calls traced; the unperturbed level, driven by
    the first sweep, is read back by the others)
    and, for ego-status knobs, open loop on the family's exported replays (``….json`` beside
    them). Returns ``{sweep: {level: {"closed": {label: summary}, "open": {label: result}}}}``."""
    from map_sim.bench import BenchRun, run_bench
    from map_sim.config_overrides import apply_overrides
    from map_sim.rollout import RunConfig
    from map_sim.runs import PolicyRecipe

    family, out = suite.sweep_family, {}
    if any(sweep.open_loop for sweep in suite.sweeps):
        spd, sequences = exported_spd(suite, root, family, executor)  # once, not per level
    for sweep in suite.sweeps:
        for level in sweep.levels:
            base = sweep_dir(root, family, sweep, level)
            cell = {"closed": {}, "open": {}}
            # each cooperative head over its own payload; a row that reads no link, over none
            for payload, rows in _payload_groups(_swept_rows(suite, root, sweep)).items():
                link = [f"observation.v2x.payload={payload}"] if payload != "none" else []
                config = apply_overrides(RunConfig(), link + sweep.overrides(level))
                runs = [BenchRun(PolicyRecipe.of(p, ckpt), _row_dir(base, p, seed)) for p, seed, ckpt in rows]
                summaries = run_bench(family, runs, suite.sweep_episodes, None, executor, config, split="test", retries=retries,
                                      trace_planner=True, on_episode=on_episode and (lambda label, record: on_episode(family, label, record)))
                cell["closed"].update({_label(p, seed): summaries[run.policy.label] for (p, seed, _), run in zip(rows, runs)})
            config = apply_overrides(RunConfig(), sweep.overrides(level))
            if sweep.open_loop:
                rows = _swept_open_rows(suite, root, sweep)
                results = scored_open_loop([(_label(p, seed), _row_dir(base, p, seed).with_suffix(".json"), p, ckpt, config)
                                            for p, seed, ckpt in rows],
                                           spd, sequences, executor, retries, on_row and (lambda label: on_row(family, label)))
                cell["open"].update({_label(p, seed): result for (p, seed, _), result in zip(rows, results)})
            out.setdefault(sweep.name, {})[level] = cell
    return out


def _read(path: Path, suite: Suite, phase: str) -> dict:
    """A result file a phase wrote; FileNotFoundError naming the phase that writes it."""
    if not path.exists():
        raise FileNotFoundError(f"{path}: not there yet; run the {phase} phase first (map-sim study --suite {suite.name} "
                                f"--phase {phase})")
    return json.loads(path.read_text())


def closed_results(suite: Suite, root: Path) -> dict[str, dict[str, dict]]:
    """The closed phase's summaries as on disk, for a report without rerunning anything. Where
    a head's training seeds shared the episodes, a row ``<head> (seeds pooled)`` after its
    seeds scores all of them as one run."""
    out = {}
    for family in suite.families:
        rows = {}
        for p, seed, _ in family_rows(suite, root, family):
            row = _row_dir(Path(root) / "closed" / family, p, seed)
            rows[_label(p, seed)] = _read(row / "summary.json", suite, "closed")
            if suite.share_episodes and seed == suite.training_seeds[-1]:
                parts = [(rows[_label(p, k)], _shared_records(_row_dir(Path(root) / "closed" / family, p, k),
                                                              rows[_label(p, k)])) for k in suite.training_seeds]
                rows[pooled_label(p)] = pooled_summary(pooled_label(p), parts)
        out[family] = rows
    return out


def reference_of(suite: Suite, head: str) -> str | None:
    """The head ``head`` is compared with episode by episode: a cooperative head's no-fusion
    twin, any other head's ``map`` (the paper's head); None for ``map`` itself, where the
    suite lacks the reference, or where the two went through different recipes: heads are
    compared only through the same recipe, or one that differs by the model config alone
    (``map-paper``'s ``paper-round0`` against ``nll-round0``: ``Recipe.trains_as``)."""
    ref = twin_of(head) or (None if head == "map" else "map")
    return ref if ref in suite.heads and suite.recipe_of(ref).trains_as(suite.recipe_of(head)) else None


def paired_results(suite: Suite, root: Path) -> dict[str, list[tuple[str, str, int | str, RunComparison]]]:
    """``{family: [(head, reference, training seed, compare.RunComparison)]}``: each head
    against ``reference_of`` it on the episodes both drove, training seed against the same
    training seed (with ``share_episodes`` seed k of every head drives the same share), and
    where the seeds share the episodes, the head's seeds pooled against the reference's
    (seed ``POOLED``): every episode of the family, each driven by the same training seed of
    the two."""
    from map_sim.compare import compare_runs

    pooled = suite.share_episodes and len(suite.training_seeds) > 1

    def seeds(base: Path, policy: str) -> list[Path]:
        return [_row_dir(base, policy, k) for k in suite.training_seeds]

    out = {}
    for family in suite.families:
        base = Path(root) / "closed" / family
        out[family] = [
            (head, ref, seed, compare_runs(seeds(base, ref), seeds(base, head)) if seed == POOLED
             else compare_runs(_row_dir(base, ref, seed), _row_dir(base, head, seed)))
            for head in suite.heads
            if (ref := reference_of(suite, head)) is not None and suite.drives(family, head) and suite.drives(family, ref)
            for seed in (*suite.training_seeds, *((POOLED,) if pooled else ()))
        ]
    return out


def pooled_label(head: str) -> str:
    return f"{head} (seeds pooled)"


def _shared_records(row: Path, summary: dict) -> list[dict]:
    """The episode records of the seeds ``row``'s summary drove (a share of the family's)."""
    if "seeds" not in summary:
        raise ValueError(f"{row / 'summary.json'}: no field 'seeds' (written before summaries recorded the seeds "
                         f"they drove); rerun the closed phase, which rewrites it from the episodes kept")
    seeds = set(summary["seeds"])
    return [r for r in read_episodes(row / "episodes.jsonl").records if r["seed"] in seeds]


def open_results(suite: Suite, root: Path) -> dict[str, dict[str, dict]]:
    """The open phase's results as on disk."""
    return {
        family: {_label(p, seed): _read(_row_dir(Path(root) / "open" / family, p, seed).with_suffix(".json"), suite, "open")
                 for p, seed, _ in _open_rows(suite, root, family)}
        for family in open_families(suite.families)
    }


def sensitivity_results(suite: Suite, root: Path) -> dict[str, dict[str, dict]]:
    """The sensitivity phase's results as on disk, shaped as ``sensitivity_phase`` returns them."""
    out: dict[str, dict[str, dict]] = {}
    for sweep in suite.sweeps:
        rows = _swept_rows(suite, root, sweep)
        for level in sweep.levels:
            base = sweep_dir(root, suite.sweep_family, sweep, level)
            out.setdefault(sweep.name, {})[level] = {
                "closed": {_label(p, seed): _read(_row_dir(base, p, seed) / "summary.json", suite, "sensitivity")
                           for p, seed, _ in rows},
                "open": {_label(p, seed): _read(_row_dir(base, p, seed).with_suffix(".json"), suite, "sensitivity")
                         for p, seed, _ in _swept_open_rows(suite, root, sweep)} if sweep.open_loop else {},
            }
    return out
