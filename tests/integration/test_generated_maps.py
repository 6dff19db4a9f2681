"""Generated maps end to end: masks line up with the lanes, routes are drivable, the expert
drives them, and the splits reach the CLI."""

import json

import numpy as np
import pytest
import shapely

from map_sim.backends.highway import HighwayBackend, draw_destination
from map_sim.geometry import to_parent
from map_sim.observe.builder import ObservationBuilder
from map_sim.policy import make_policy
from map_sim.rollout import run_episode
from map_sim.scenarios import get_scenario
from map_sim.types import COMMAND_FORWARD, COMMAND_LEFT, COMMAND_RIGHT
from tests.cli_runner import assert_one_line_error, invoke

# A sample across splits and layouts: 1- and 2-lane roads, both ring sizes.
SAMPLES = [("intersection-v2", s) for s in (5, 17, 100003, 200011, 200042)] + [
    ("roundabout-v2", s) for s in (3, 100002, 200004, 200009)
]


@pytest.fixture(scope="module")
def backend():
    b = HighwayBackend()
    yield b
    b.close()


@pytest.mark.parametrize("scenario,seed", SAMPLES)
def test_masks_line_up_with_the_lanes_and_the_route_is_drivable(backend, scenario, seed):
    spec = get_scenario(scenario)
    ctx, world = backend.reset(spec, seed, 10)
    road_map, route = ctx.road_map, ctx.route
    # The route runs on the drivable area end to end, along lanes that continue into each other.
    assert shapely.contains_xy(road_map.drivable, route.centreline[:, 0], route.centreline[:, 1]).all()
    lanes = {lane.id: lane for lane in road_map.lanes}
    for a, b in zip(route.lane_ids, route.lane_ids[1:]):
        assert b in lanes[a].successors, (a, b)
    assert route.length > 60

    builder = ObservationBuilder()
    builder.reset(ctx)
    masks = builder.map_masks(world)
    grid = builder.config.grid
    x, y = grid.cell_centres
    cells = to_parent(np.stack([x, y], -1).reshape(-1, 2), world.ego.xy, world.ego.heading)
    truth = shapely.contains_xy(road_map.drivable, cells[:, 0], cells[:, 1]).reshape(x.shape)
    # The raster is the polygon sampled at cell centres: they differ only along its edges.
    assert (masks[0] == truth).mean() > 0.99
    inner = shapely.contains_xy(road_map.drivable.buffer(-1.0), cells[:, 0], cells[:, 1]).reshape(x.shape)
    outer = ~shapely.contains_xy(road_map.drivable.buffer(1.0), cells[:, 0], cells[:, 1]).reshape(x.shape)
    assert masks[0][inner].all() and not masks[0][outer].any()
    # Painted dividers lie on lane edges, never out on the kerb-less open road.
    if masks[1].any():
        drawn = cells[masks[1].reshape(-1).astype(bool)]
        assert shapely.distance(road_map.dividers, shapely.points(drawn)).max() < 1.0
    assert road_map.map_id.startswith(spec.env)


def test_each_map_has_its_own_road_and_a_seed_always_the_same(backend):
    spec = get_scenario("intersection-v2")
    first = [backend.reset(spec, s, 10)[0] for s in (0, 1, 0)]
    assert first[0].road_map.map_id == first[2].road_map.map_id != first[1].road_map.map_id
    np.testing.assert_array_equal(first[0].route.centreline, first[2].route.centreline)


def test_route_commands_follow_the_destination(backend):
    spec = get_scenario("intersection-v2")
    expected = {"o1": COMMAND_RIGHT, "o2": COMMAND_FORWARD, "o3": COMMAND_LEFT}
    seen = set()
    for seed in range(100020, 100032):
        ctx, _ = backend.reset(spec, seed, 10)
        destination = draw_destination(spec, seed)
        assert ctx.route.command == expected[destination], (seed, destination)
        seen.add(destination)
    assert seen == set(expected)


@pytest.mark.parametrize("scenario,seed", [("intersection-v2", 100000), ("roundabout-v2", 100000)])
def test_the_expert_drives_a_generated_map_to_its_route_end(scenario, seed):
    log = run_episode(get_scenario(scenario), make_policy("expert"), seed)
    assert log.termination == "route_end"


def test_collect_refuses_test_episodes_and_records_an_override(tmp_path):
    out = tmp_path / "data"
    r = invoke("collect", "--scenario", "intersection-v2", "--seed", "199999", "--episodes", "2", "--out", out)
    assert_one_line_error(r, "--seed: collect refuses test episodes", "first 200000", "--allow-test-split")
    assert not out.exists()
    r = invoke("collect", "--scenario", "intersection-v1", "--seed", "20000", "--episodes", "1", "--out", out,
               "--driver", "constant-velocity", "--allow-test-split")
    assert r.exit_code == 0, r.stderr
    meta = json.loads((out / "meta.json").read_text())
    assert meta["allow_test_split"] is True and meta["scenario_splits"] == {"test": 1}
    # train refuses the data it made, unless told too.
    r = invoke("train", "--data", out, "--out", tmp_path / "m.safetensors", "--epochs", "1")
    assert_one_line_error(r, "--data: train refuses test episodes", "1 test episodes of intersection-v1", "--allow-test-split")
    assert not (tmp_path / "m.safetensors").exists()


def test_bench_names_its_split_everywhere(tmp_path):
    out = tmp_path / "run"
    r = invoke("bench", "--scenario", "roundabout-v2", "--split", "dev", "--episodes", "2", "--time-limit", "1",
               "--policy", "constant-velocity", "--no-calibrate", "--out", out)
    assert r.exit_code == 0, r.stderr
    assert "roundabout-v2, dev split: 2 episodes from seed 100000" in r.stdout.replace("\n", " ").replace("  ", " ") or \
        "dev split" in r.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["split"], summary["seed"], summary["episodes"]) == ("dev", 100000, 2)
    lines = [json.loads(x) for x in (out / "episodes.jsonl").read_text().splitlines()]
    assert [(x["seed"], x["split"], x["map_id"]) for x in lines] == [(100000, "dev", 1000), (100001, "dev", 1001)]
    r = invoke("bench", "--scenario", "roundabout-v2", "--seed", "5", "--episodes", "1", "--no-calibrate", "--out", out)
    assert_one_line_error(r, "--seed: seeds 5–5 are not all in the test split of roundabout-v2")
    r = invoke("bench", "--scenario", "roundabout-v2", "--split", "val", "--no-calibrate", "--out", out)
    assert_one_line_error(r, "--split: scenario roundabout-v2 has no split 'val'; valid: train, dev, test")


def test_scenarios_lists_every_split():
    r = invoke("scenarios")
    assert r.exit_code == 0
    rows = [[c.strip() for c in line.split("│")[1:-1]] for line in r.stdout.splitlines() if line.count("│") == 6]
    assert ["intersection-v2", "test", "100000", "200000–299999", "2000–2099"] in rows
    assert ["roundabout-v2", "train", "100000", "0–99999", "0–499"] in rows
    assert ["intersection-v1", "dev", "11000", "0–999, 10000–19999", "the fixed road"] in rows
