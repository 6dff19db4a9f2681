"""run_jobs: job order whatever the finishing order, retries, and one outcome per job."""

from dataclasses import replace

from map_sim.runs import EpisodeJob, EpisodeOutcome, PolicyRecipe, run_jobs
from map_sim.runs.worker import EpisodeWorker


class ReversingExecutor:
    """Holds up to three jobs and finishes them last-submitted first; fails each seed listed in
    ``fail`` on its first ``times`` attempts."""

    capacity = 3
    description = {"kind": "test"}

    def __init__(self, fail=(), times=1):
        self.queue, self.fail, self.times, self.tries = [], set(fail), times, {}

    def submit(self, key, job):
        self.queue.append((key, job))

    def wait(self):
        done = []
        while self.queue:
            key, job = self.queue.pop()
            self.tries[job.seed] = self.tries.get(job.seed, 0) + 1
            if job.seed in self.fail and self.tries[job.seed] <= self.times:
                done.append((key, EpisodeOutcome(job, failure=f"boom {job.seed}")))
            else:
                done.append((key, EpisodeOutcome(job, record={"seed": job.seed})))
        return done

    def close(self):
        pass


def jobs(n):
    return [EpisodeJob("intersection-v1", s, PolicyRecipe("expert")) for s in range(n)]


def test_outcomes_come_in_job_order():
    out = list(run_jobs(jobs(7), ReversingExecutor()))
    assert [o.job.seed for o in out] == list(range(7)) and all(o.ok and o.attempts == 1 for o in out)


def test_a_failed_job_is_retried_then_reported_once():
    ex = ReversingExecutor(fail={2, 4}, times=1)
    out = list(run_jobs(jobs(6), ex, retries=1))
    assert [o.job.seed for o in out] == list(range(6)) and all(o.ok for o in out)
    assert {o.job.seed: o.attempts for o in out} == {0: 1, 1: 1, 2: 2, 3: 1, 4: 2, 5: 1}
    ex = ReversingExecutor(fail={3}, times=5)
    out = list(run_jobs(jobs(5), ex, retries=2))
    assert [o.job.seed for o in out] == list(range(5))
    (failed,) = [o for o in out if not o.ok]
    assert failed.job.seed == 3 and failed.attempts == 3 and failed.failure == "boom 3" and ex.tries[3] == 3


def test_an_exception_in_the_episode_becomes_a_failure_naming_it(tmp_path):
    worker = EpisodeWorker()
    missing = tmp_path / "gone.safetensors"
    missing.write_bytes(b"x")
    recipe = PolicyRecipe.of("map", missing)
    missing.unlink()
    outcome = worker.run(EpisodeJob("intersection-v1", 0, recipe))
    assert not outcome.ok and outcome.failure.startswith("FileNotFoundError: ") and "gone.safetensors" in outcome.failure


def test_run_key_separates_checkpoints_by_content_and_configs_by_value(tmp_path):
    a, b, c = tmp_path / "a" / "x.safetensors", tmp_path / "b" / "x.safetensors", tmp_path / "c.safetensors"
    for path, data in ((a, b"one"), (b, b"two"), (c, b"one")):
        path.parent.mkdir(exist_ok=True)
        path.write_bytes(data)
    ra, rb, rc = (PolicyRecipe.of("map", p) for p in (a, b, c))
    assert ra.label != rb.label and ra.label.startswith("map@x-") and ra.checkpoint_sha256 == rc.checkpoint_sha256
    job = EpisodeJob("intersection-v1", 0, ra)
    assert job.run_key != replace(job, policy=rb).run_key
    from map_sim.rollout import RunConfig

    assert job.run_key != replace(job, config=RunConfig(time_limit_s=0.1)).run_key
    assert job.run_key == replace(job, config=RunConfig()).run_key
