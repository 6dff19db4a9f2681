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


def _beside_route(route, s: float, lateral_m: float) -> tuple[np.ndarray, float]:
    """The point ``lateral_m`` left of the route's centreline at arc length ``s``, and the heading there."""
    from map_sim.geometry import interpolate_polyline, polyline_heading

    h = float(polyline_heading(route.centreline, route.s, np.array([s]))[0])
    centre = interpolate_polyline(route.centreline, route.s, np.array([s]))[0]
    return centre + lateral_m * np.array([-np.sin(h), np.cos(h)]), h


def _standing_pedestrian_beside_the_path(observation, ego_offset_m: float):
    """``observation`` with the ego moved ``ego_offset_m`` right of its route's centreline and a
    pedestrian standing 8 m ahead, 0.1 m clear of the box of an ego on the centreline."""
    from map_sim.geometry import project_to_polyline
    from map_sim.types import AGENT_PEDESTRIAN

    priv = observation.privileged
    route, ego = priv.context.route, priv.world.ego
    s0 = float(project_to_polyline(ego.xy[None], route.centreline, route.s)[0][0])
    (x, y), h = _beside_route(route, s0, -ego_offset_m)
    ego = replace(ego, x=float(x), y=float(y), heading=h, speed=3.0)
    (px, py), _ = _beside_route(route, s0 + 8.0, -(ego.width / 2 + 0.25 + 0.1))
    agents = agents_at(len(priv.world.agents.valid), [(0, 99, px, py, 0.0, 0.0)])
    agents.length[0] = agents.width[0] = 0.5
    agents.kind[0] = AGENT_PEDESTRIAN
    world = replace(priv.world, ego=ego, agents=agents)
    return replace(observation, privileged=replace(priv, world=world))


def test_a_standing_pedestrian_is_passed_closely_but_checked_where_the_ego_really_is(intersection_observation):
    # SUMO dev 100002 / 100011: the ego 0.1-0.15 m right of its centreline brushed a pedestrian
    # waiting at a crosswalk's start that the plan, checked on the centreline, cleared.
    on_line = ExpertPolicy().act(_standing_pedestrian_beside_the_path(intersection_observation, 0.0))
    assert on_line.waypoints[-1, 0] > 8.0  # 0.1 m clear: it drives past
    off_line = ExpertPolicy().act(_standing_pedestrian_beside_the_path(intersection_observation, 0.2))
    assert off_line.waypoints[-1, 0] < 8.0 - 2.5  # 0.1 m into it: it stops short


def _pedestrian_at_the_apex_of_a_right_turn(side: float, clear_m: float):
    """The first observation of intersection-v1 seed 2 (a right turn, radius ~13 m) with the ego
    on its centreline at 6 m/s, 6 m before the turn's apex, and a pedestrian standing at the
    apex on the inside (``side`` -1) or the outside (+1), ``clear_m`` beyond the side of the
    ego's bare box there."""
    from map_sim.rollout import ClosedLoop
    from map_sim.scenarios import get_scenario
    from map_sim.types import AGENT_PEDESTRIAN
    from policies.baselines.expert import route_curvature, smoothed

    loop = ClosedLoop(get_scenario("intersection-v1"))
    loop.reset(2)
    observation = loop.observe(privileged=True)
    loop.close()
    priv = observation.privileged
    route, ego = priv.context.route, priv.world.ego
    apex = float(route.s[np.argmax(np.abs(smoothed(route_curvature(route))))])
    (x, y), h = _beside_route(route, apex - 6.0, 0.0)
    ego = replace(ego, x=float(x), y=float(y), heading=h, speed=6.0)
    (px, py), _ = _beside_route(route, apex, side * (ego.width / 2 + 0.25 + clear_m))
    agents = agents_at(len(priv.world.agents.valid), [(0, 99, px, py, 0.0, 0.0)])
    agents.length[0] = agents.width[0] = 0.5
    agents.kind[0] = AGENT_PEDESTRIAN
    world = replace(priv.world, ego=ego, agents=agents)
    return replace(observation, privileged=replace(priv, world=world))


def test_a_standing_pedestrian_inside_a_turn_is_checked_against_the_box_s_off_tracking():
    # SUMO dev: right turns hit a pedestrian standing at the crossing after the turn. The
    # bicycle's reference is the box centre and its rear axle the box's rear, which runs
    # L²κ/8 inside the centre's path: 0.24 m for the 5 m box on this ~13 m radius. So 0.25 m
    # inside is too close (the widening by the tracker's lookahead chord used before, 0.13 m,
    # drove on), 0.4 m inside is clear, and on the outside, where the box's ends already sweep
    # further, 0.3 m stays clear only if the widening is on the inside alone.
    inside = ExpertPolicy().act(_pedestrian_at_the_apex_of_a_right_turn(-1.0, 0.25))
    assert np.linalg.norm(inside.waypoints[-1]) < 6.0 - 2.5  # in the swept path: it stops short
    clear = ExpertPolicy().act(_pedestrian_at_the_apex_of_a_right_turn(-1.0, 0.4))
    assert np.linalg.norm(clear.waypoints[-1]) > 8.0
    outside = ExpertPolicy().act(_pedestrian_at_the_apex_of_a_right_turn(+1.0, 0.3))
    assert np.linalg.norm(outside.waypoints[-1]) > 8.0  # clear: it drives on


def _crawling_towards_a_car_standing_in_the_junction(observation, gap_m: float):
    """``observation`` with the ego on its route at 2 m/s, its front 3 m before the route's
    first conflict zone, and a car standing on the route ``gap_m`` beyond the zone's start."""
    from policies.baselines.prediction import conflict_zones

    priv = observation.privileged
    route, ego = priv.context.route, priv.world.ego
    zone = conflict_zones(priv.context.road_map, route)[0][0]
    (x, y), h = _beside_route(route, zone - 3.0 - ego.length / 2, 0.0)
    ego = replace(ego, x=float(x), y=float(y), heading=h, speed=2.0)
    (cx, cy), ch = _beside_route(route, zone + gap_m, 0.0)
    agents = agents_at(len(priv.world.agents.valid), [(0, 99, cx, cy, ch, 0.0)])
    world = replace(priv.world, ego=ego, agents=agents)
    return replace(observation, privileged=replace(priv, world=world)), zone - 3.0 - ego.length / 2


def test_a_junction_is_entered_accelerating_or_not_at_all(intersection_observation):
    # With a car standing 16 m into the junction, driving on at 2 m/s stays clear of it for the
    # 5 s check only because it is slow: it would crawl in and stand inside the junction. The
    # expert waits short of the zone instead (its plan ends before the zone's start).
    from map_sim.geometry import project_to_polyline

    observation, s_ego = _crawling_towards_a_car_standing_in_the_junction(intersection_observation, 16.0)
    priv = observation.privileged
    route, ego = priv.context.route, priv.world.ego
    plan = ExpertPolicy().act(observation)
    end = WorldPlan.from_plan(plan, ego, 0.0).path[-1]
    s_end = float(project_to_polyline(end[None], route.centreline, route.s)[0][0])
    assert plan.info["accel"] < 0.0 or plan.info["stop_line"]
    assert s_end < s_ego + 3.0  # the front, 3 m before the zone, stays out of it


def _standing(observation, speed: float = 0.0):
    priv = observation.privileged
    world = replace(priv.world, ego=replace(priv.world.ego, speed=speed))
    return replace(observation, privileged=replace(priv, world=world))


def test_a_committed_expert_keeps_going_on_a_shorter_clear_horizon_until_it_is_moving(intersection_observation, monkeypatch):
    # Every candidate's first predicted conflict is set by hand: none at the first call (the
    # standing ego starts), 4 s at the later ones, between the committed 3 s and the usual 5 s.
    from policies.baselines.expert import CommittedExpertPolicy

    conflict = [np.inf]
    monkeypatch.setattr(ExpertPolicy, "_first_conflict", lambda self, s, *args: np.full(len(s), conflict[0]))

    def advance(policy, observation):
        return float(np.linalg.norm(policy.act(observation).waypoints[-1]))

    fresh, committed = ExpertPolicy(), CommittedExpertPolicy()
    standing = _standing(intersection_observation)
    assert advance(fresh, standing) >= 5.0 and advance(committed, standing) >= 5.0  # both start
    conflict[0] = 4.0
    assert advance(fresh, standing) < 0.5  # decided afresh: 4 s is not clear enough, it stays
    assert advance(committed, standing) >= 5.0  # committed: 4 s > 3 s, it keeps going
    assert advance(committed, _standing(intersection_observation, 3.5)) < 5.0  # moving: the usual 5 s again
    committed.reset(0)
    assert advance(committed, standing) < 0.5  # a new episode starts uncommitted
