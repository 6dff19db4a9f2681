"""Sink recipes: picklable descriptions of the sinks a job wants, built inside its worker.

``make(policies)`` gets the worker's policy cache (``EpisodeWorker.policy``), so a labeller is
loaded once per worker, not once per episode.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from map_sim.runs.jobs import PolicyRecipe


@dataclass(frozen=True)
class RecordRerun:
    """Write each episode to ``directory`` as a rerun ``.rrd`` (product: its path)."""

    directory: str
    config: dict = field(default_factory=dict, hash=False, compare=False)

    def make(self, policies):
        from map_sim.record.rerun import RerunSink

        return RerunSink(self.directory, self.config)


@dataclass(frozen=True)
class CollectSamples:
    """Turn each episode into training samples (product: the field arrays of
    ``map_sim.dataset``); with ``labeller``, that policy labels the states the driver visits."""

    labeller: PolicyRecipe | None = None

    def make(self, policies):
        from map_sim.dataset import SampleCollector

        return SampleCollector(policies(self.labeller) if self.labeller is not None else None)


@dataclass(frozen=True)
class TracePlanner:
    """Keep each planner call's command, speed and reported scalars (product: the trace of
    ``map_sim.planner_trace``)."""

    def make(self, policies):
        from map_sim.planner_trace import PlannerTraceSink

        return PlannerTraceSink()
