"""The privileged expert's plan in hand-made situations."""

from dataclasses import replace

import numpy as np

from map_sim.control import WorldPlan, track
from policies.baselines.expert import ExpertPolicy
from tests.builders import agents_at


def _standing_behind_a_stopped_car(observation, offset_m: float):
    """``observation`` with the ego standing ``offset_m`` left of where it was (off its route's
    centreline) and a stopped car 8 m ahead of it."""
    priv = observation.privileged
    ego = priv.world.ego
    h = ego.heading
    ego = replace(ego, x=ego.x - offset_m * np.sin(h), y=ego.y + offset_m * np.cos(h), speed=0.0)
    ahead = ego.xy + 8.0 * np.array([np.cos(h), np.sin(h)])
    agents = agents_at(len(priv.world.agents.valid), [(0, 99, ahead[0], ahead[1], h, 0.0)])
    world = replace(priv.world, ego=ego, agents=agents)
    return replace(observation, privileged=replace(priv, world=world)), ego


def test_a_standing_expert_holds_where_it_stands_off_the_centreline(intersection_observation):
    # The stop used to be drawn on the centreline, 0.5 m beside the ego: the tracker crept
    # towards it at every replan and a car waiting at a roundabout entry rolled into the ring.
    observation, ego = _standing_behind_a_stopped_car(intersection_observation, 0.5)
    plan = ExpertPolicy().act(observation)
    assert np.array_equal(plan.waypoints, np.zeros_like(plan.waypoints))
    control = track(WorldPlan.from_plan(plan, ego, 0.0), ego, 0.0)
    assert control.acceleration <= 0.0 and control.steering == 0.0


def test_a_moving_expert_still_plans_along_its_route(intersection_observation):
    plan = ExpertPolicy().act(intersection_observation)
    assert plan.waypoints[-1, 0] > 10.0  # it drives on: the hold applies to stops only
