"""The SUMO backend with real SUMO: scenes, determinism, one simulation per process, signals."""

import numpy as np
import pytest
import shapely

from map_sim import events
from map_sim.backends.sumo import SumoBackend, load_network
from map_sim.backends.sumo import _libsumo as libsumo  # the module the backend drives
from map_sim.geometry import box_corners, project_to_polyline
from map_sim.maps import draw_signalised_junction
from map_sim.policy import fallback_plan, make_policy
from map_sim.rollout import ClosedLoop, RunConfig, run_episode
from map_sim.scenarios import get_scenario
from map_sim.types import AGENT_PEDESTRIAN, AGENT_VEHICLE, COMMAND_FORWARD, COMMAND_LEFT, COMMAND_RIGHT, Control

SPEC = get_scenario("sumo-intersection-v1")
DEV = 100000  # dev seeds: 100000 right, 100003 left, 100004 straight (drawn by seed)


@pytest.fixture
def backend():
    b = SumoBackend()
    yield b
    b.close()


def test_a_scene_has_the_layouts_junction_a_route_through_it_and_traffic(backend):
    ctx, world = backend.reset(SPEC, DEV, 10)
    layout = draw_signalised_junction(SPEC.map_id(DEV))
    road_map = ctx.road_map
    assert len(road_map.crosswalks) == sum(layout.crosswalk)
    assert road_map.map_id == load_network(layout).road_map.map_id
    route_line = shapely.LineString(ctx.route.centreline)
    assert road_map.drivable.buffer(0.05).contains(route_line)  # the route is drivable end to end
    lanes = {lane.id: lane for lane in road_map.lanes}
    assert all(i in lanes for i in ctx.route.lane_ids) and ctx.route.lane_ids[1].startswith(":C0_")
    assert ctx.route.command == COMMAND_RIGHT
    assert world.ego.speed == 8.0 and np.hypot(*(world.ego.xy - ctx.route.centreline[0])) < 1e-6
    assert world.agents.valid.sum() > 3  # the warm-up left traffic on the roads
    assert {light for _, light in world.signals} <= set("rRyYgGou") and world.signals


def test_every_passage_is_a_chain_of_lanes_each_starting_where_the_last_ends():
    network = load_network(draw_signalised_junction(SPEC.map_id(DEV + 5)))
    lanes = {lane.id: lane for lane in network.road_map.lanes}
    left = next(p for p in network.passages if p.direction == "l")
    assert len(left.lanes) == 4  # approach, two junction lanes (it waits half-way), exit
    for passage in network.passages:
        for a, b in zip(passage.lanes[:-1], passage.lanes[1:]):
            assert b in lanes[a].successors
            assert np.hypot(*(lanes[a].centreline[-1] - lanes[b].centreline[0])) < 0.1


def test_every_passage_turns_smoothly_through_its_junction():
    # netconvert's default 5 points per junction lane made a right turn four chords meeting at
    # 27-39°: the ego cannot follow such a corner and cut inside it, off the road (dev 100040).
    # With 20 points no vertex of any passage turns by more than 12°.
    network = load_network(draw_signalised_junction(SPEC.map_id(100040)))
    lanes = {lane.id: lane for lane in network.road_map.lanes}
    for passage in network.passages:
        line = np.concatenate([lanes[lane].centreline for lane in passage.lanes])
        step = np.diff(line, axis=0)
        step = step[np.hypot(*step.T) > 1e-6]  # the joints repeat a point
        heading = np.unwrap(np.arctan2(step[:, 1], step[:, 0]))
        assert np.degrees(np.abs(np.diff(heading))).max() < 12.0, passage.direction


def test_the_sidewalk_corners_of_a_junction_are_not_drivable():
    import sumolib

    network = load_network(draw_signalised_junction(SPEC.map_id(DEV)))
    net = sumolib.net.readNet(str(network.path), withInternal=True, withPedestrianConnections=True)
    lanes = shapely.union_all([lane.polygon for lane in network.road_map.lanes])
    corners = [lane.getShape() for edge in net.getEdges(withInternal=True) if edge.getID().startswith(":C0_w") for lane in edge.getLanes()]
    assert len(corners) == 4  # one per corner of a four-leg junction
    for corner in corners:
        kerb = shapely.Polygon(corner).difference(lanes)  # where no driving lane crosses it
        assert kerb.area > 20.0 and network.road_map.drivable.intersection(kerb).area < 0.01


def test_the_same_seed_gives_the_same_episode(backend):
    def run(seed):
        _, first = backend.reset(SPEC, seed, 10)
        worlds = [first] + [backend.step(Control(0.5, 0.0)) for _ in range(30)]
        return np.array([[w.ego.x, w.ego.y] for w in worlds]), [w.agents.xy[w.agents.valid] for w in worlds]

    ego_a, agents_a = run(DEV + 1)
    ego_b, agents_b = run(DEV + 1)
    assert np.array_equal(ego_a, ego_b)
    assert all(np.array_equal(a, b) for a, b in zip(agents_a, agents_b))
    _, agents_c = run(DEV + 2)
    assert not all(len(a) == len(c) and np.array_equal(a, c) for a, c in zip(agents_a, agents_c))


def test_a_second_simulation_in_the_process_is_refused(backend):
    backend.reset(SPEC, DEV, 10)
    other = SumoBackend()
    with pytest.raises(RuntimeError, match="one simulation per process"):
        other.reset(SPEC, DEV, 10)
    backend.close()
    other.reset(SPEC, DEV, 10)  # free again once the first is closed
    other.close()


def test_run_episode_without_a_loop_closes_its_simulation_so_the_next_one_can_start():
    short = RunConfig(time_limit_s=1.0)
    policy = make_policy("constant-velocity")
    first = run_episode(SPEC, policy, DEV, short)
    second = run_episode(SPEC, policy, DEV, short)  # refused while the first held libsumo
    assert first.frames[-1].world.time == second.frames[-1].world.time == pytest.approx(1.0)


def test_a_worker_gives_each_sumo_config_its_turn_with_libsumo():
    # The study runs SUMO jobs of several configs through one worker (a cooperative head's
    # link, a sweep level, an export): a warm SUMO loop of another config is closed first,
    # where the second config's loop would have been refused libsumo.
    from map_sim.runs import EpisodeJob, PolicyRecipe
    from map_sim.runs.worker import EpisodeWorker

    worker, policy = EpisodeWorker(), PolicyRecipe.of("constant-velocity")
    configs = (RunConfig(time_limit_s=1.0), RunConfig(time_limit_s=1.5), RunConfig(time_limit_s=1.0))
    outcomes = [worker.run(EpisodeJob(SPEC.id, DEV, policy, config)) for config in configs]
    worker.close()
    assert [o.failure for o in outcomes] == [None, None, None]
    assert [o.record["sim_time_s"] for o in outcomes] == pytest.approx([1.0, 1.5, 1.0])


def test_the_red_light_flag_is_the_signal_where_the_front_crosses_the_stop_line(backend):
    # Driven at constant speed, the ego crosses its stop line on whatever the signal shows;
    # the flag must be set exactly on the crossing step, and exactly when that was red.
    seen = set()
    for seed in range(DEV, DEV + 12):
        ctx, previous = backend.reset(SPEC, seed, 10)
        junction_lane = ctx.route.lane_ids[1]
        start = next(lane for lane in ctx.road_map.lanes if lane.id == junction_lane).centreline[0]
        stop_s = float(project_to_polyline(start[None], ctx.route.centreline, ctx.route.s)[0][0])
        for _ in range(150):
            world = backend.step(Control(0.0, 0.0))
            crossed = _front_s(ctx, previous) <= stop_s < _front_s(ctx, world)
            assert world.ego_entered_red == (crossed and dict(world.signals)[junction_lane] in "rR")
            if crossed:
                seen.add(world.ego_entered_red)
                break
            previous = world
    assert seen == {True, False}  # both cases happened


def _front_s(ctx, world) -> float:
    """Route arc length (m) of the ego's front bumper."""
    s = project_to_polyline(world.ego.xy[None], ctx.route.centreline, ctx.route.s)[0][0]
    return float(s) + world.ego.length / 2


@pytest.mark.parametrize("seed, command", [(DEV, COMMAND_RIGHT), (DEV + 3, COMMAND_LEFT), (DEV + 4, COMMAND_FORWARD)])
def test_the_expert_drives_right_left_and_straight_without_running_a_red(seed, command):
    from policies.baselines.expert import ExpertPolicy

    loop = ClosedLoop(SPEC, RunConfig())
    try:
        log = run_episode(SPEC, ExpertPolicy(), seed, loop=loop)
    finally:
        loop.backend.close()
    assert loop.context.route.command == command
    assert log.termination == "route_end"
    assert not any(frame.world.ego_entered_red for frame in log.frames)


def test_pedestrians_are_agents_that_walk_over_the_crosswalks(backend):
    ctx, world = backend.reset(SPEC, DEV + 6, 10)
    crosswalks = shapely.union_all(ctx.road_map.crosswalks)
    on_crosswalk = False
    for _ in range(300):
        a = world.agents
        walkers = a.valid & (a.kind == AGENT_PEDESTRIAN)
        assert np.all(a.length[walkers] == 0.5) and np.all(a.width[walkers] == 0.5)
        on_crosswalk |= bool(shapely.contains_xy(crosswalks, a.xy[walkers, 0], a.xy[walkers, 1]).any())
        world = backend.step(Control(0.0, 0.0))
    assert on_crosswalk


@pytest.mark.parametrize("seed, kind", [(DEV + 2, AGENT_VEHICLE), (DEV, AGENT_PEDESTRIAN)])
def test_driving_blind_into_a_car_or_a_pedestrian_is_a_collision_that_sumo_reports_too(backend, seed, kind):
    # At constant speed the ego runs into a car (DEV + 2) or a pedestrian on a crossing (DEV):
    # our box check finds the contact, and SUMO's own list reports the same agent on the same
    # step, once, however long the boxes keep overlapping.
    backend.reset(SPEC, seed, 10)
    for _ in range(200):
        world = backend.step(Control(0.0, 0.0))
        assert world.simulator_contacts is not None
        if events.ego_collides(world):
            break
    else:
        pytest.fail("no collision")
    a, e = world.agents, world.ego
    hit = events.overlaps(box_corners(e.xy, e.heading, e.length, e.width)[None], a.corners(), a.valid)
    assert set(a.kind[hit]) == {kind}
    assert {agent for agent, _ in world.simulator_contacts} & set(a.ids[hit])
    later = [backend.step(Control(0.0, 0.0)).simulator_contacts for _ in range(3)]
    assert not {agent for contacts in later for agent, _ in contacts} & set(a.ids[hit])


def test_a_sumo_failure_ends_the_episode_as_backend_error_and_the_next_episode_runs():
    loop = ClosedLoop(SPEC, RunConfig())
    try:
        loop.reset(DEV)
        loop.advance(fallback_plan(8.0))
        libsumo().vehicle.remove("ego")  # SUMO loses the ego: the next moveToXY raises
        assert loop.advance(fallback_plan(8.0)) == "backend_error"
        log = loop.log("test")
        assert "SUMO failed in step 6" in log.error and "ego" in log.error and len(log.frames) == 6
        loop.reset(DEV + 1)
        assert loop.advance(fallback_plan(8.0)) == ""
    finally:
        loop.close()


def test_a_recording_draws_each_signal_in_its_state_at_every_step(tmp_path):
    from map_sim.record.rerun import RerunSink, read_column

    sink = RerunSink(tmp_path)
    loop = ClosedLoop(SPEC, RunConfig(time_limit_s=2.0))
    try:
        log = run_episode(SPEC, make_policy("constant-velocity"), DEV, loop=loop, sinks=(sink,))
    finally:
        loop.close()
    times, labels = read_column(sink.result(), "/world/signals", "labels")
    assert np.allclose(times, log.times)
    assert labels == [[light for _, light in frame.world.signals] for frame in log.frames]


ARTERIAL = get_scenario("sumo-arterial-v1")


def test_an_arterial_route_runs_through_every_junction_and_each_stop_line_flags_a_red(backend):
    from map_sim.maps import draw_signalised_arterial

    crossed = set()
    for seed in range(DEV, DEV + 4):
        ctx, previous = backend.reset(ARTERIAL, seed, 10)
        layout = draw_signalised_arterial(ARTERIAL.map_id(seed))
        lanes = {lane.id: lane for lane in ctx.road_map.lanes}
        first = [i for i, a in zip(ctx.route.lane_ids[1:], ctx.route.lane_ids) if i.startswith(":") and not a.startswith(":")]
        assert [lane.split("_")[0] for lane in first] == [f":C{k}" for k in range(len(layout.junctions))]
        assert ctx.road_map.drivable.buffer(0.05).contains(shapely.LineString(ctx.route.centreline))
        stops = [float(project_to_polyline(lanes[lane].centreline[:1], ctx.route.centreline, ctx.route.s)[0][0]) for lane in first]
        for _ in range(500):  # constant speed through every stop line, whatever the lights show
            world = backend.step(Control(0.0, 0.0))
            lights = dict(world.signals)
            hits = [(k, lights[lane]) for k, (s, lane) in enumerate(zip(stops, first)) if _front_s(ctx, previous) <= s < _front_s(ctx, world)]
            assert world.ego_entered_red == any(light in "rR" for _, light in hits)
            crossed |= {(k, light in "rR") for k, light in hits}
            previous = world
            if _front_s(ctx, world) > stops[-1] + 1:
                break
    assert {k for k, _ in crossed} >= {0, 1} and {red for _, red in crossed} == {True, False}


def test_the_expert_drives_an_arterial_through_two_junctions_without_running_a_red():
    from policies.baselines.expert import ExpertPolicy

    loop = ClosedLoop(ARTERIAL, RunConfig())
    try:
        log = run_episode(ARTERIAL, ExpertPolicy(), DEV + 3, loop=loop)
    finally:
        loop.close()
    assert sum(1 for a, b in zip(log.context.route.lane_ids, log.context.route.lane_ids[1:]) if b.startswith(":") and not a.startswith(":")) == 2
    assert log.termination == "route_end"
    assert not any(frame.world.ego_entered_red for frame in log.frames)


def test_the_world_state_holds_every_agent_within_the_sensing_range_and_none_beyond():
    from map_sim.backends.sumo import EGO_ID, SENSING_RANGE_M

    backend = SumoBackend(demand_veh_s=(0.4, 0.4))  # an arterial with traffic well beyond the range
    try:
        ctx, world = backend.reset(ARTERIAL, DEV, 10)
        ts = libsumo()
        beyond = 0
        for step in range(30):
            world = backend.step(Control(0.0, 0.0))
            front = np.array(ts.vehicle.getPosition(EGO_ID))
            # SUMO's positions: a vehicle's front bumper, a person's centre
            positions = {v: ts.vehicle.getPosition(v) for v in ts.vehicle.getIDList() if v != EGO_ID}
            positions |= {p: ts.person.getPosition(p) for p in ts.person.getIDList()}
            distance = {k: np.hypot(*(np.array(xy) - front)) for k, xy in positions.items()}
            near = sorted(k for k, d in distance.items() if d < SENSING_RANGE_M - 0.5)
            far = [k for k, d in distance.items() if d > SENSING_RANGE_M + 0.5]
            beyond += len(far)
            held = set(world.agents.ids[world.agents.valid].tolist())
            assert len(near) <= world.agents.capacity
            assert {backend._slots.id_of(k) for k in near} <= held  # every near agent, with its id
            assert not held & {backend._slots.id_of(k) for k in far}  # and none far
    finally:
        backend.close()
    assert beyond > 20  # the range did leave agents out
