"""The BEV's optional signals channel and the stop bars it draws, on a hand-built road."""

import dataclasses

import numpy as np
import pytest
import shapely

from map_sim.observe.bev import PerceptionConfig
from map_sim.observe.builder import ObservationBuilder, ObservationConfig
from map_sim.observe.signals import stop_bar_corners
from map_sim.types import EgoState, Lane, ScenarioContext, WorldState
from tests.builders import agents_at, straight_road, straight_route

PERFECT = PerceptionConfig(range_m=1e3, occlusion=False, dropout=0.0, jitter_m=0.0, jitter_rad=0.0)


def junction_road():
    """The straight test road plus a 3.5 m junction lane that starts at x = 20.3 along +x."""
    road = straight_road()
    centre = np.stack([np.linspace(20.3, 40.3, 21), np.zeros(21)], -1)
    lane = Lane(":C_0_0", centre, 3.5, 10.0, shapely.LineString(centre).buffer(1.75, cap_style="flat"))
    return dataclasses.replace(road, lanes=road.lanes + (lane,))


def observe(light: str, signals: bool, perception=PERFECT):
    road = junction_road()
    builder = ObservationBuilder(ObservationConfig(perception=perception, signals=signals))
    builder.reset(ScenarioContext("test-v1", 0, road, straight_route(), 0.1, 30.0))
    world = WorldState(0.0, 0, EgoState(0.0, 0.0, 0.0, 5.0, 5.0, 2.0), agents_at(2, []), signals=((":C_0_0", light),))
    return builder, builder.build([world])


def test_a_stop_bar_lies_across_the_lane_just_before_its_start():
    corners = stop_bar_corners(junction_road(), [":C_0_0"])
    assert corners.shape == (1, 4, 2)
    assert np.allclose(np.sort(corners[0, :, 0]), [19.3, 19.3, 20.3, 20.3])
    assert np.allclose(np.sort(corners[0, :, 1]), [-1.75, -1.75, 1.75, 1.75])


@pytest.mark.parametrize("light", ["r", "y", "u"])
def test_a_red_or_amber_light_is_drawn_where_its_bar_lies(light):
    builder, obs = observe(light, signals=True)
    assert obs.channels[-1] == "signals" and obs.bev.shape[0] == 6
    x, y = builder.config.grid.cell_centres
    inside = (x > 19.3 + 0.01) & (x < 20.3 - 0.01) & (np.abs(y) < 1.75 - 0.01)
    near = (x > 19.3 - 0.01) & (x < 20.3 + 0.01) & (np.abs(y) < 1.75 + 0.01)
    drawn = obs.bev[-1] > 0
    assert inside.any() and np.all(drawn[inside]) and not np.any(drawn & ~near)


def test_a_green_light_draws_nothing_and_the_other_channels_do_not_change():
    for perception in (PERFECT, PerceptionConfig()):  # with noise too: no extra random draws
        _, green = observe("G", signals=True, perception=perception)
        _, without = observe("r", signals=False, perception=perception)
        assert not green.bev[-1].any()
        assert without.channels == green.channels[:-1] and np.array_equal(without.bev, green.bev[:-1])


def test_a_bar_out_of_perception_range_is_not_seen():
    _, obs = observe("r", signals=True, perception=dataclasses.replace(PERFECT, range_m=15.0))
    assert not obs.bev[-1].any()
