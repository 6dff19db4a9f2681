"""log-replay's plans on hand-built logs with known answers (its end-to-end reproduction of
exported episodes is tested in tests/integration/test_spd_replay.py)."""

from dataclasses import replace

import numpy as np
import pytest

from map_sim.geometry import to_parent
from map_sim.policy import make_policy
from map_sim.types import EgoState, LoggedEgo


def replaying(observation, logged: LoggedEgo, ego: EgoState, time: float):
    """``observation`` with its ground truth moved onto ``logged`` at ``time`` s."""
    priv = observation.privileged
    world = replace(priv.world, ego=ego, time=time)
    return replace(observation, time=time, privileged=replace(priv, world=world, context=replace(priv.context, logged_ego=logged)))


def straight_log(speed=10.0, duration=1.0):
    times = np.arange(0.0, duration + 1e-9, 0.1)
    xy = np.stack([speed * times, np.zeros_like(times)], -1)
    return LoggedEgo("0000", times, xy, np.zeros_like(times), np.full_like(times, speed))


def test_near_the_end_of_its_log_the_plan_drives_on_at_the_last_speed(intersection_observation):
    # 0.1 s before a 10 m/s log ends: the rest of the plan is the log continued, 5 m per 0.5 s
    # (clamped to the logged path's end, it was a plan to stop there).
    log = straight_log()
    ego = EgoState(9.0, 0.0, 0.0, 10.0, intersection_observation.privileged.world.ego.length, intersection_observation.privileged.world.ego.width)
    plan = make_policy("log-replay").act(replaying(intersection_observation, log, ego, 0.9))
    world = to_parent(plan.waypoints, ego.xy, ego.heading)
    assert np.diff(world[2:, 0]) == pytest.approx(np.full(7, 5.0), abs=0.05)
    assert world[-1] == pytest.approx([9.0 + 50.0, 0.0], abs=0.1)


def test_where_the_log_stands_the_plan_is_to_stand(intersection_observation):
    log = straight_log(speed=0.0)
    ego = EgoState(0.0, 0.0, 0.0, 0.0, intersection_observation.privileged.world.ego.length, intersection_observation.privileged.world.ego.width)
    plan = make_policy("log-replay").act(replaying(intersection_observation, log, ego, 0.3))
    assert np.abs(plan.waypoints).max() == 0.0
