"""Map generators, connector geometry, splits: known answers and invariants."""

import numpy as np
import pytest
from highway_env.road.road import RoadNetwork

from map_sim.backends.highway_networks import (
    PolylineLane,
    intersection_network,
    predict_constant_steering,
    roundabout_network,
)
from map_sim.maps import KERB_TURN_MIN_RADIUS_M, connector, draw_intersection, draw_roundabout, fillet
from map_sim.scenarios import get_scenario, refuse_test_split, scenario_ids


def test_a_map_id_always_draws_the_same_layout_and_ids_differ():
    assert draw_intersection(7) == draw_intersection(7)
    assert draw_roundabout(7) == draw_roundabout(7)
    assert len({draw_intersection(m) for m in range(50)}) == 50
    assert len({draw_roundabout(m) for m in range(50)}) == 50


def test_intersection_parameters_cover_their_ranges():
    layouts = [draw_intersection(m) for m in range(300)]
    lanes = {n for lay in layouts for n in lay.lanes}
    widths = np.array([w for lay in layouts for w in lay.lane_width_m])
    skew = np.array([((a - 90 - 90 * k) + 180) % 360 - 180 for lay in layouts for k, a in enumerate(lay.approach_deg)])
    assert lanes == {1, 2}
    assert 3.0 <= widths.min() < 3.1 and 3.9 < widths.max() <= 4.0
    assert np.abs(skew).max() <= 15.0 + 1e-9 and np.abs(skew).max() > 14.0
    assert {lay.road(c) for c in range(4) for lay in layouts[:1]} == {0, 1}


def test_every_kerb_turn_is_wide_enough_for_a_5_m_car():
    for m in range(200):
        lay = draw_intersection(m)
        radii = [lay._kerb_turn_radius(c, list(lay.stop_distances_m)) for c in range(4)]
        assert min(radii) >= KERB_TURN_MIN_RADIUS_M - 1e-9, (m, radii)


def test_roundabout_nodes_keep_their_order_round_the_ring():
    for m in range(200):
        lay = draw_roundabout(m)
        gaps = [((a - b) + 180) % 360 - 180 for a, b in zip(lay.leg_deg, lay.leg_deg[1:] + lay.leg_deg[:1])]
        assert min(abs(g) for g in gaps) > 2 * lay.node_offset_deg


def test_connector_turn_is_a_quarter_circle_of_the_widest_radius():
    p0, p3 = np.array([0.0, 0.0]), np.array([10.0, 10.0])
    h0, h3 = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    turn, reach, radius = fillet(p0, h0, p3, h3)
    assert turn == pytest.approx(np.pi / 2) and reach == pytest.approx(10.0) and radius == pytest.approx(10.0)
    pts = connector(p0, h0, p3, h3)
    np.testing.assert_allclose(pts[[0, -1]], [p0, p3], atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(pts - [0.0, 10.0], axis=1), 10.0, atol=1e-3)
    step = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    assert step.max() < 0.51 and step.min() > 0.45


def test_connector_with_a_straight_lead_in_and_a_near_straight_link():
    # Lines meet 10 m ahead of p0 but only 4 m behind p3: 6 m straight, then a 4 m-radius arc.
    pts = connector(np.array([0.0, 0.0]), np.array([1.0, 0.0]), np.array([10.0, 4.0]), np.array([0.0, 1.0]))
    on_lead_in = pts[pts[:, 0] <= 6.0]
    np.testing.assert_allclose(on_lead_in[:, 1], 0.0, atol=1e-9)
    # A lane change (no turn) is a smooth S joining both ends, tangent at each.
    s = connector(np.array([0.0, 0.0]), np.array([1.0, 0.0]), np.array([20.0, 3.0]), np.array([1.0, 0.0]))
    np.testing.assert_allclose(s[[0, -1]], [[0, 0], [20, 3]], atol=1e-9)
    assert np.all(np.diff(s[:, 0]) > 0) and abs(s[1, 1] - s[0, 1]) < 0.05 and abs(s[-1, 1] - s[-2, 1]) < 0.05


def test_polyline_lane_coordinates_round_trip():
    lane = PolylineLane(connector(np.array([0.0, 0.0]), np.array([1.0, 0.0]), np.array([10.0, 10.0]), np.array([0.0, 1.0])), 3.5, (0, 0))
    assert lane.length == pytest.approx(np.pi * 5, rel=1e-3)
    for s, lat in [(0.0, 0.0), (3.0, 1.0), (7.5, -1.2), (lane.length, 0.5), (-2.0, 0.3), (lane.length + 3.0, -0.4)]:
        back = lane.local_coordinates(lane.position(s, lat))
        np.testing.assert_allclose(back, (s, lat), atol=0.05)
    assert lane.heading_at(0.0) == pytest.approx(0.0, abs=0.06)
    assert lane.heading_at(lane.length) == pytest.approx(np.pi / 2, abs=0.06)


def test_indexed_network_finds_the_same_lane_as_highway_env():
    rng = np.random.default_rng(0)
    for net in (intersection_network(draw_intersection(3)), roundabout_network(draw_roundabout(3))):
        for _ in range(1500):
            p = rng.uniform(-60, 60, 2)
            h = rng.uniform(-np.pi, np.pi) if rng.random() < 0.9 else None
            assert net.get_closest_lane_index(p, h) == RoadNetwork.get_closest_lane_index(net, p, h)


@pytest.mark.parametrize("steering", [0.0, 0.21, -0.6])
def test_constant_steering_prediction_equals_highway_env_bit_for_bit_without_a_copy(steering, monkeypatch):
    import copy

    from highway_env.road.road import Road
    from highway_env.vehicle.kinematics import Vehicle

    road = Road(intersection_network(draw_intersection(1)))
    v = Vehicle(road, np.array([1.7, 40.3]), heading=-1.3, speed=7.9)
    v.action = {"steering": steering, "acceleration": 1.5}
    road.vehicles.append(v)
    times = np.arange(0.25, 3, 0.25)
    theirs = Vehicle.predict_trajectory_constant_speed(v, times)
    monkeypatch.setattr(copy, "deepcopy", lambda *_: pytest.fail("the fast path deep-copied the vehicle"))
    ours = predict_constant_steering(v, times)
    assert all(np.array_equal(a, b) for a, b in zip(ours[0], theirs[0], strict=True))
    assert list(ours[1]) == list(theirs[1])


def test_splits_are_disjoint_in_seeds_and_generated_maps():
    for sid in scenario_ids():
        spec = get_scenario(sid)
        assert [s.name for s in spec.splits] == ["train", "dev", "test"]
        seeds = [set().union(*(set(r) for r in s.seeds)) for s in spec.splits]
        assert not (seeds[0] & seeds[1] or seeds[0] & seeds[2] or seeds[1] & seeds[2]), sid
        if spec.maps is not None:
            maps = [set(s.maps) for s in spec.splits]
            assert not (maps[0] & maps[2] or maps[1] & maps[2] or maps[0] & maps[1]), sid


def test_seed_to_map_known_answers_and_errors():
    spec = get_scenario("intersection-v2")
    assert spec.split_of(200000).name == "test" and spec.map_id(200000) == 2000
    assert spec.map_id(200001) == 2001 and spec.map_id(200100) == 2000
    assert spec.map_id(5) == 5 and spec.map_id(505) == 5 and spec.map_id(100003) == 1003
    assert get_scenario("intersection-v1").map_id(20000) is None
    with pytest.raises(ValueError, match=r"seed 300000 is in no split of intersection-v2 \(train: seeds 0–99999 on maps 0–499"):
        spec.split_of(300000)
    assert spec.split_seeds("test", None, 3) == [200000, 200001, 200002]
    with pytest.raises(ValueError, match=r"seeds 5–6 are not all in the test split of intersection-v2 \(seeds 200000–299999"):
        spec.split_seeds("test", 5, 2)
    with pytest.raises(ValueError, match="has no split 'val'; valid: train, dev, test"):
        spec.split("val")


def test_test_episodes_are_refused_unless_allowed():
    spec = get_scenario("roundabout-v2")
    assert refuse_test_split(spec, [0, 1, 100000], False, "collect") == {"train": 2, "dev": 1}
    with pytest.raises(ValueError, match=r"collect refuses test episodes \(1 of the seeds, first 200007, .*--allow-test-split"):
        refuse_test_split(spec, [199999, 200007], False, "collect")
    assert refuse_test_split(spec, [200007], True, "collect") == {"test": 1}
