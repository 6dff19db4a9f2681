"""The one place an EpisodeJob is turned into an EpisodeOutcome, whichever executor calls it.

A worker keeps what is expensive to build across its jobs: each policy recipe's planner
(loaded once) and each (scenario, config)'s simulator (kept warm; ``ClosedLoop.reset``
rebuilds the scene per seed).
"""

from __future__ import annotations

import os
import time
import traceback

from map_sim.rollout import ClosedLoop, run_episode
from map_sim.runs.jobs import EpisodeJob, EpisodeOutcome, OpenLoopJob, PolicyRecipe


def set_torch_threads(threads: int) -> None:
    """Limit torch's intra-op threads in this process, if torch is installed (map_sim itself
    never needs it: the import happens only here, lazily). BLAS pools are sized by the
    environment the process was started with (``executors.thread_limits``)."""
    try:
        import torch
    except ImportError:
        return
    torch.set_num_threads(threads)


class EpisodeWorker:
    """Runs jobs one after another, keeping planners and simulators warm between them."""

    def __init__(self, name: str = "local", threads: int | None = None) -> None:
        self.name = name
        if threads is not None:
            set_torch_threads(threads)
        self._policies: dict[PolicyRecipe, object] = {}
        self._loops: dict[tuple, ClosedLoop] = {}

    def policy(self, recipe: PolicyRecipe):
        if recipe not in self._policies:
            self._policies[recipe] = recipe.make()
        return self._policies[recipe]

    def _loop(self, job: EpisodeJob) -> ClosedLoop:
        key = (job.scenario_id, job.scenario_options, job.config)
        if key not in self._loops:
            spec = job.spec()
            # A simulator that allows one simulation per process (libsumo) is kept warm for one
            # (scenario, config) at a time: the next SUMO job of another config or scenario (a
            # sweep level, a V2X payload, an export) closes it first.
            for other, loop in list(self._loops.items()):
                if loop.backend.one_per_process and loop.spec.backend == spec.backend:
                    self._loops.pop(other).close()
            self._loops[key] = ClosedLoop(spec, job.config)
        return self._loops[key]

    def run(self, job: EpisodeJob | OpenLoopJob) -> EpisodeOutcome:
        """The job's outcome; an exception in the episode becomes a failure outcome (and the
        simulator it may have left half-stepped is rebuilt for the next job). An open-loop
        job's result is its outcome's record."""
        from map_sim.bench import episode_record

        start = time.perf_counter()
        if isinstance(job, OpenLoopJob):
            try:
                return EpisodeOutcome(job, job.run(), worker=self.name, wall_s=time.perf_counter() - start)
            except Exception as exc:  # noqa: BLE001 - reported like an episode's failure
                return EpisodeOutcome(job, failure=_reason(exc), worker=self.name, wall_s=time.perf_counter() - start)
        try:
            loop = self._loop(job)
            sinks = tuple(recipe.make(self.policy) for recipe in job.sinks)
            log = run_episode(loop.spec, self.policy(job.policy), job.seed, loop=loop, sinks=sinks)
            record = episode_record(log, job)
            products = tuple(sink.result() for sink in sinks)
        except Exception as exc:  # noqa: BLE001 - every failure is reported, with where it happened
            self._drop_loop(job)
            return EpisodeOutcome(job, failure=_reason(exc), worker=self.name, wall_s=time.perf_counter() - start)
        return EpisodeOutcome(
            job, record, products, log if job.keep_log else None, worker=self.name, wall_s=time.perf_counter() - start
        )

    def _drop_loop(self, job: EpisodeJob) -> None:
        loop = self._loops.pop((job.scenario_id, job.scenario_options, job.config), None)
        if loop is not None:
            try:
                loop.close()
            except Exception:  # noqa: BLE001 - a broken simulator may fail to close; it is discarded anyway
                pass

    def close(self) -> None:
        for loop in self._loops.values():
            loop.close()
        self._loops.clear()


def _reason(exc: Exception) -> str:
    """A failure as one line: the exception and where it was raised."""
    where = traceback.extract_tb(exc.__traceback__)[-1]
    return f"{type(exc).__name__}: {exc} ({os.path.basename(where.filename)}:{where.lineno})"
