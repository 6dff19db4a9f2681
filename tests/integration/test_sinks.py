"""Sinks see inside the loop without changing it: the DAgger driver gets what any non-privileged
policy gets, the labeller gets ground truth, and off-road ends episodes by the metric's rule."""

import numpy as np
import pytest

from map_sim.dataset import SampleCollector
from map_sim.metrics.aggregate import score_episode
from map_sim.policy import make_policy
from map_sim.rollout import ClosedLoop, RunConfig, run_episode
from map_sim.scenarios import get_scenario
from map_sim.sinks import EpisodeSink

SHORT = RunConfig(time_limit_s=3.0)


class Spy:
    """Wraps a policy and keeps every observation it is given."""

    def __init__(self, inner):
        self.inner, self.name, self.needs_privileged = inner, inner.name, inner.needs_privileged
        self.seen = []

    def reset(self, seed):
        self.seen = []
        self.inner.reset(seed)

    def act(self, observation):
        self.seen.append(observation)
        return self.inner.act(observation)


class Calls(EpisodeSink):
    """Counts what a sink is called with, in order."""

    def __init__(self):
        self.events = []

    def on_reset(self, context, world):
        self.events.append(("reset", context.seed, world.step))

    def on_observation(self, observation):
        self.events.append(("observation", observation.time))

    def on_plan(self, call):
        self.events.append(("plan", call.time, call.ego.x))

    def on_frame(self, frame):
        self.events.append(("frame", frame.world.step))

    def on_end(self, log):
        self.events.append(("end", len(log.frames)))


@pytest.fixture(scope="module")
def loop():
    lp = ClosedLoop(get_scenario("intersection-v1"), SHORT)
    yield lp
    lp.close()


def test_the_dagger_driver_sees_what_a_plain_run_shows_it_and_the_labeller_sees_ground_truth(loop):
    plain = Spy(make_policy("constant-velocity"))
    run_episode(loop.spec, plain, 2, loop=loop)
    driver, labeller = Spy(make_policy("constant-velocity")), Spy(make_policy("expert"))
    collector = SampleCollector(labeller)
    log = run_episode(loop.spec, driver, 2, loop=loop, sinks=(collector,))
    assert len(driver.seen) == len(plain.seen) == len(labeller.seen) == len(log.plan_calls) > 1
    assert all(o.privileged is None for o in driver.seen)
    assert all(o.privileged is not None for o in labeller.seen)
    for a, b in zip(driver.seen, plain.seen):  # bit for bit: the sink changed nothing the driver sees
        assert np.array_equal(a.bev, b.bev) and a.can_bus == b.can_bus and a.time == b.time
    samples = collector.result()
    # Labels are the labeller's plans at the driver's states, not what the driver did.
    expert_plans = [np.asarray(make_policy("expert").act(o).waypoints, np.float32) for o in labeller.seen]
    assert np.allclose(samples["future_xy"], np.stack(expert_plans))


def test_sinks_are_called_in_order_with_the_pose_each_plan_was_issued_at(loop):
    calls = Calls()
    log = run_episode(loop.spec, make_policy("expert"), 1, loop=loop, sinks=(calls,))
    kinds = [e[0] for e in calls.events]
    assert kinds[0] == "reset" and kinds[-1] == "end" and calls.events[-1][1] == len(log.frames)
    assert kinds.count("frame") == len(log.frames) - 1 and kinds.count("plan") == len(log.plan_calls)
    plans = [e for e in calls.events if e[0] == "plan"]
    for (_, t, x), call, k in zip(plans, log.plan_calls, [i for i, f in enumerate(log.frames) if f.plan_call]):
        issued = log.frames[k - 1].world  # the state the plan was made from
        assert t == call.time == issued.time and x == issued.ego.x
    # An observation precedes each plan.
    assert [kinds[i - 1] for i, k in enumerate(kinds) if k == "plan"] == ["observation"] * len(plans)


def test_an_episode_ends_offroad_exactly_when_the_metric_counts_it():
    spec = get_scenario("intersection-v1")
    lp = ClosedLoop(spec, RunConfig(on_collision="continue"))
    cv = make_policy("constant-velocity")
    ended = []
    try:
        for seed in range(6):  # constant velocity leaves the road on every turning route
            log = run_episode(spec, cv, seed, loop=lp)
            assert score_episode(log)["offroad"] == float(log.termination == "offroad"), seed
            ended.append(log.termination)
    finally:
        lp.close()
    assert "offroad" in ended and set(ended) - {"offroad"}
