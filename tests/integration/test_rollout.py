"""The closed loop end to end on highway-env."""

import numpy as np
import pytest

from map_sim.metrics.aggregate import score_episode
from map_sim.policy import make_policy
from map_sim.rollout import ClosedLoop, RunConfig, run_episode
from map_sim.scenarios import get_scenario
from map_sim.types import Plan


@pytest.fixture(scope="module")
def loop():
    lp = ClosedLoop(get_scenario("intersection-v1"))
    yield lp
    lp.close()


def test_expert_completes_its_route(loop):
    log = run_episode(loop.spec, make_policy("expert"), 1, loop=loop)
    m = score_episode(log)
    assert log.termination == "route_end"
    assert m["collision"] == 0 and m["offroad"] == 0 and m["route_completion"] > 0.95
    # Planner at 2 Hz against a 10 Hz simulator: a plan call every 5 steps.
    calls = [i for i, f in enumerate(log.frames) if f.plan_call]
    assert calls[:3] == [1, 6, 11]


def test_same_seed_same_episode(loop):
    a = run_episode(loop.spec, make_policy("expert"), 4, loop=loop)
    b = run_episode(loop.spec, make_policy("expert"), 4, loop=loop)
    assert np.array_equal(a.ego, b.ego) and a.termination == b.termination


class _Broken:
    """Returns a NaN plan on every other call and a wrongly shaped one otherwise."""

    name = "broken"
    needs_privileged = False

    def reset(self, seed):
        self.calls = 0

    def act(self, obs):
        self.calls += 1
        return Plan(np.full((10, 2), np.nan)) if self.calls % 2 else Plan(np.zeros((5, 2)))


def test_invalid_plans_are_replaced_and_counted(loop):
    log = run_episode(loop.spec, _Broken(), 0, config=None, loop=loop)
    calls = log.plan_calls
    assert all(c.invalid for c in calls) and score_episode(log)["plan_invalid"] == len(calls)
    assert {c.reason for c in calls} == {"waypoints contain NaN or inf", "waypoints shape (5, 2), expected (10, 2)"}
    assert all(c.plan.info.get("fallback") for c in calls)
    assert log.ego[-1, 3] < 1.0  # the fallback brakes the ego to a stop


def test_collision_can_end_or_continue(loop):
    cv = make_policy("constant-velocity")  # drives into crossing traffic on seed 4
    end = run_episode(loop.spec, cv, 4, RunConfig(on_collision="end", time_limit_s=15.0))
    assert end.termination == "collision"
    cont = run_episode(loop.spec, cv, 4, RunConfig(on_collision="continue", time_limit_s=15.0))
    assert len(cont.frames) > len(end.frames) and score_episode(cont)["collision"] == 1.0


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"sim_hz": 10, "plan_hz": 3.0}, "whole multiple"),
        ({"on_collision": "bounce"}, "on_collision"),
        ({"time_limit_s": -1.0}, "time_limit_s"),
        ({"sim_hz": 0}, "sim_hz"),
    ],
)
def test_bad_run_config(kwargs, match):
    with pytest.raises(ValueError, match=match):
        RunConfig(**kwargs)


def test_other_rates():
    log = run_episode(get_scenario("merge"), make_policy("expert"), 0, RunConfig(sim_hz=20, plan_hz=4.0, time_limit_s=3.0))
    assert log.dt == pytest.approx(0.05) and log.times[-1] == pytest.approx(3.0)
    assert [i for i, f in enumerate(log.frames) if f.plan_call][:2] == [1, 6]
