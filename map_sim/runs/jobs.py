"""What one episode run is, as plain picklable data: the job, and what came back from it.

An ``EpisodeJob`` names everything that decides the episode (scenario id and options, seed,
policy recipe, run config) and what to bring back (sink recipes, the log). Identical jobs give identical
episodes on any executor; ``run_key`` is how result files recognise an episode already run.
An ``OpenLoopJob`` is one policy's open-loop scoring of an SPD export, run by the same
executors (a study scores many rows on one export).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from map_sim.policy import file_sha256, make_policy, policy_label
from map_sim.rollout import RunConfig
from map_sim.sinks import EpisodeSink


@dataclass(frozen=True)
class PolicyRecipe:
    """A registered policy and, for learned ones, the weights to load instead of the shipped ones.

    Weights are identified by content: two different files of the same name are two recipes,
    the same bytes under two names one (``label`` carries the hash)."""

    name: str
    checkpoint: str | None = None
    checkpoint_sha256: str | None = None

    @classmethod
    def of(cls, name: str, checkpoint: str | Path | None = None) -> PolicyRecipe:
        if checkpoint is None:
            return cls(name)
        return cls(name, str(checkpoint), file_sha256(checkpoint))

    @property
    def label(self) -> str:
        """The run's policy name (``policy_label``)."""
        return policy_label(self.name, self.checkpoint, self.checkpoint_sha256)

    def make(self):
        return make_policy(self.name, self.checkpoint)


def config_hash(config: RunConfig) -> str:
    """16 hex digits identifying a run config (canonical JSON of every field)."""
    from map_sim.results import config_dict

    text = json.dumps(config_dict(config), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


class SinkRecipe(Protocol):
    """Picklable instructions for building a sink inside the worker that runs the episode."""

    def make(self, policies) -> EpisodeSink: ...


@dataclass(frozen=True)
class EpisodeJob:
    """One episode to run. ``sinks`` are built where it runs, and their ``result()``s come
    back in order as ``EpisodeOutcome.products``; ``keep_log`` brings the EpisodeLog back too
    (export needs it; a benchmark needs only the record)."""

    scenario_id: str
    seed: int
    policy: PolicyRecipe
    config: RunConfig = field(default_factory=RunConfig)
    sinks: tuple[SinkRecipe, ...] = ()
    keep_log: bool = False
    scenario_options: tuple[tuple[str, str], ...] = ()

    @property
    def run_key(self) -> tuple:
        """(scenario id, seed, policy label, checkpoint hash, config hash), plus the scenario
        options where there are any (an SPD root and agent mode decide a replay's episode)."""
        key = (self.scenario_id, self.seed, self.policy.label, self.policy.checkpoint_sha256, config_hash(self.config))
        return key + (self.scenario_options,) if self.scenario_options else key

    def spec(self):
        """The job's scenario spec, with its options set."""
        from map_sim.scenarios import get_scenario

        return get_scenario(self.scenario_id).with_options(dict(self.scenario_options))


@dataclass(frozen=True)
class OpenLoopJob:
    """``policy`` scored open loop on ``sequences`` of the SPD export at ``spd_root``
    (``dair.side_by_side.open_loop_result``), the ego status corrupted by ``ego_status`` (an
    ``EgoStatusPerturbation``) if given, the replays' roadside units heard over an ideal link
    with payload ``v2x`` unless "none". Its outcome's ``record`` is the result."""

    spd_root: str
    sequences: tuple[str, ...]
    policy: PolicyRecipe
    ego_status: Any = None
    v2x: str = "none"

    def run(self) -> dict:
        from map_sim.dair.side_by_side import open_loop_result
        from map_sim.v2x.link import V2XConfig

        checkpoint = Path(self.policy.checkpoint) if self.policy.checkpoint else None
        return open_loop_result(Path(self.spd_root), list(self.sequences), self.policy.name, checkpoint,
                                ego_status=self.ego_status, v2x=V2XConfig(self.v2x) if self.v2x != "none" else None)


@dataclass(frozen=True)
class EpisodeOutcome:
    """What came back from one job: its episode ``record`` (see ``bench.episode_record``),
    the sinks' products, the log if asked for, or a ``failure`` reason instead. ``attempts``
    counts tries (retries + 1); ``worker`` names who ran the last one; ``wall_s`` its time."""

    job: EpisodeJob | OpenLoopJob
    record: dict | None = None
    products: tuple = ()
    log: Any = None
    failure: str | None = None
    attempts: int = 1
    worker: str = ""
    wall_s: float = 0.0

    @property
    def ok(self) -> bool:
        return self.failure is None
