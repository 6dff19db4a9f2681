import numpy as np
import pytest

from map_sim.backends.highway import HighwayBackend
from map_sim.geometry import Grid
from map_sim.observe.bev import PerceptionConfig
from map_sim.observe.builder import ObservationBuilder, ObservationConfig
from map_sim.scenarios import get_scenario
from map_sim.types import Control


@pytest.fixture(scope="module")
def episode():
    b = HighwayBackend()
    ctx, w = b.reset(get_scenario("intersection-v1"), 2, 10)
    history = [w]
    for _ in range(15):
        history.append(b.step(Control(0.0, 0.0)))
    b.close()
    return ctx, history


def test_shapes_dtypes_and_channels(episode):
    ctx, history = episode
    builder = ObservationBuilder()
    builder.reset(ctx)
    obs = builder.build(history, privileged=True)
    assert obs.bev.shape == (5, 200, 200) and obs.bev.dtype == np.uint8
    assert set(np.unique(obs.bev)) <= {0, 255}
    assert obs.channels == ("agents@-0.0s", "agents@-0.5s", "agents@-1.0s", "road_surface", "lane_markings")
    masks = obs.privileged.map_masks
    assert masks.shape == (4, 200, 200) and set(np.unique(masks)) <= {0, 1}
    assert masks[0, 100, 100] == 1  # the ego stands on the drivable area
    assert masks[2].sum() == 0  # highway-env has no crosswalks
    assert builder.build(history, privileged=False).privileged is None


def test_road_surface_is_degraded_not_ground_truth(episode):
    ctx, history = episode
    builder = ObservationBuilder()
    builder.reset(ctx)
    obs = builder.build(history, privileged=True)
    seen = obs.bev[3] > 0
    truth = obs.privileged.map_masks[0] > 0
    r, _ = builder.config.grid.polar
    assert not seen[r > builder.config.perception.range_m].any()  # range limit
    assert seen.sum() < truth.sum()  # occlusion + dropout remove road
    assert (seen & truth).sum() / seen.sum() > 0.9  # what is seen is mostly right


def test_perfect_perception_matches_ground_truth(episode):
    ctx, history = episode
    perfect = PerceptionConfig(range_m=1e3, occlusion=False, dropout=0.0, jitter_m=0.0, jitter_rad=0.0)
    builder = ObservationBuilder(ObservationConfig(perception=perfect))
    builder.reset(ctx)
    obs = builder.build(history, privileged=True)
    assert np.array_equal(obs.bev[3] > 0, obs.privileged.map_masks[0] > 0)


def test_same_seed_same_observation(episode):
    ctx, history = episode
    a, b = ObservationBuilder(), ObservationBuilder()
    a.reset(ctx)
    b.reset(ctx)
    assert np.array_equal(a.build(history).bev, b.build(history).bev)


def test_configurable_grid_and_history(episode):
    ctx, history = episode
    cfg = ObservationConfig(grid=Grid(100, 1.0), agent_history_s=(0.0, 0.3))
    builder = ObservationBuilder(cfg)
    builder.reset(ctx)
    obs = builder.build(history)
    assert obs.bev.shape == (4, 100, 100)


def test_can_bus_speed_from_pose_differences(episode):
    ctx, history = episode
    builder = ObservationBuilder()
    builder.reset(ctx)
    cb = builder.build(history).can_bus
    e0, e1 = history[-2].ego, history[-1].ego
    assert cb.speed == pytest.approx(np.hypot(e1.x - e0.x, e1.y - e0.y) / 0.1)
    assert cb.command == builder.build(history, privileged=True).command


@pytest.mark.parametrize(
    "kwargs, match", [({"can_bus_dt": "nominal"}, "can_bus_dt"), ({"agent_history_s": ()}, "agent_history_s")]
)
def test_bad_config_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ObservationConfig(**kwargs)


def test_the_world_raster_of_every_map_of_a_split_stays_cached():
    # A study drives each row over a split's 100 maps in turn: all of them must still be
    # cached when the next row comes back to the first (a replay map's raster takes seconds).
    import dataclasses

    from map_sim.observe import map_mask
    from tests.builders import straight_road

    maps = [dataclasses.replace(straight_road(0.0, 20.0), map_id=f"test:cache:{k}") for k in range(map_mask.MAX_CACHED_MAPS + 1)]
    first = map_mask.world_raster(maps[0], 0.5)
    for road_map in maps[1:100]:
        map_mask.world_raster(road_map, 0.5)
    assert map_mask.world_raster(maps[0], 0.5) is first  # 100 maps: none rebuilt
    for road_map in maps[100:]:
        map_mask.world_raster(road_map, 0.5)
    assert map_mask.world_raster(maps[0], 0.5) is not first  # bounded: the oldest went
