"""A simulator failure mid-episode ends that episode as backend_error and keeps its frames."""

import pytest

from map_sim.backends import BackendError
from map_sim.bench import episode_record
from map_sim.policy import fallback_plan
from map_sim.rollout import ClosedLoop, RunConfig
from map_sim.runs.jobs import EpisodeJob, PolicyRecipe
from map_sim.scenarios import get_scenario
from map_sim.types import EgoState, ScenarioContext, WorldState
from tests.builders import agents_at, straight_road, straight_route


class FailingBackend:
    """A straight road; the ego rolls at its speed and the simulator fails at step ``fail_at``."""

    pinned = False
    one_per_process = False

    def __init__(self, fail_at: int) -> None:
        self.fail_at, self.steps, self.closed = fail_at, 0, False

    def reset(self, spec, seed, sim_hz):
        self.steps = 0
        ctx = ScenarioContext(spec.id, seed, straight_road(), straight_route(), 1 / sim_hz, 30.0)
        return ctx, self._world(EgoState(0.0, 0.0, 0.0, 5.0, 5.0, 2.0))

    def _world(self, ego):
        return WorldState(self.steps / 10, self.steps, ego, agents_at(2, []))

    def step(self, control):
        self.steps += 1
        if self.steps == self.fail_at:
            raise BackendError("SUMO failed in step 7: TraCIException: Vehicle 'ego' is not known")
        return self._world(EgoState(0.5 * self.steps, 0.0, 0.0, 5.0, 5.0, 2.0))

    def close(self):
        self.closed = True


def test_a_backend_error_ends_the_episode_with_its_message_and_keeps_the_frames():
    spec = get_scenario("intersection-v2")
    loop = ClosedLoop(spec, RunConfig(), backend=FailingBackend(fail_at=7))
    loop.reset(100000)
    assert loop.advance(fallback_plan(5.0)) == ""  # steps 1-5
    assert loop.advance(fallback_plan(5.0)) == "backend_error"  # fails on step 7
    log = loop.log("test")
    assert log.termination == "backend_error" and "not known" in log.error
    assert len(log.frames) == 7 and log.frames[-1].world.step == 6  # reset + 6 good steps
    with pytest.raises(RuntimeError, match="already ended"):
        loop.advance(fallback_plan(5.0))
    record = episode_record(log, EpisodeJob(spec.id, 100000, PolicyRecipe("constant-velocity"), RunConfig()))
    assert record["termination"] == "backend_error" and record["error"] == log.error
    assert record["steps"] == 6 and record["metrics"]["success"] == 0.0
    assert "simulator_contacts" not in record  # this simulator reports no collision list
    loop.reset(100001)  # the loop (and the run) goes on
    assert loop.termination == "" and loop.error == ""


def test_other_exceptions_are_bugs_and_propagate():
    class Broken(FailingBackend):
        def step(self, control):
            raise ValueError("a bug")

    loop = ClosedLoop(get_scenario("intersection-v2"), RunConfig(), backend=Broken(0))
    loop.reset(100000)
    with pytest.raises(ValueError, match="a bug"):
        loop.advance(fallback_plan(5.0))

