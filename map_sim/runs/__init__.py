"""Running many episodes one way: jobs, executors (local, process pool, Ray) and sink recipes.

``run_jobs(jobs, executor)`` is the only loop over episodes; ``bench``, ``collect`` and
``export-spd`` (and the study) build their jobs and consume its outcomes in job order; the
study's open-loop scoring runs as ``OpenLoopJob``s on the same executors.
"""

from map_sim.runs.executors import DEFAULT_THREADS, EXECUTORS, default_workers, make_executor, run_jobs
from map_sim.runs.jobs import EpisodeJob, EpisodeOutcome, OpenLoopJob, PolicyRecipe, config_hash

__all__ = [
    "DEFAULT_THREADS",
    "EXECUTORS",
    "EpisodeJob",
    "EpisodeOutcome",
    "OpenLoopJob",
    "PolicyRecipe",
    "config_hash",
    "default_workers",
    "make_executor",
    "run_jobs",
]
