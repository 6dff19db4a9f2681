"""Planner traces: what the sink keeps per call, and the summary by command and speed band,
on hand-made calls whose groups and means are computed by hand."""

import numpy as np
import pytest

from map_sim.bench import planner_info
from map_sim.planner_trace import PlannerTraceSink, info_by_situation, speed_band
from map_sim.types import COMMAND_FORWARD, COMMAND_LEFT, CanBus, Observation, Plan, PlanCall


def _observation(time, command, speed):
    return Observation(time, np.zeros((1, 2, 2), np.uint8), ("road",), CanBus(speed, 0.0, 0.0, 0.0, 0.0, command, 0.1))


def _call(info, invalid=False):
    return PlanCall(Plan(np.zeros((10, 2)), info=info), 1.0, invalid)


def _trace(calls):
    sink = PlannerTraceSink()
    sink.on_reset(None, None)
    for obs, call in calls:
        sink.on_observation(obs)
        sink.on_plan(call)
    return sink.result()


def test_the_sink_keeps_command_speed_and_finite_scalars_per_call():
    trace = _trace([
        (_observation(0.0, COMMAND_FORWARD, 8.0), _call({"alpha": np.float32(0.25), "map_masks": np.ones((4, 2, 2)), "tag": "x"})),
        (_observation(0.5, COMMAND_LEFT, 0.2), _call({"alpha": 0.75, "k": 3})),
        (_observation(1.0, COMMAND_LEFT, 3.0), _call({"alpha": float("nan")})),  # the UniV2X head's α
        (_observation(1.5, COMMAND_LEFT, 3.0), _call({"alpha": 0.5}, invalid=True)),  # a fallback plan was followed
    ])
    assert trace == {
        "time": [0.0, 0.5, 1.0, 1.5], "command": ["forward", "left", "left", "left"], "speed": [8.0, 0.2, 3.0, 3.0],
        "invalid": [False, False, False, True], "info": {"alpha": [0.25, 0.75, None, None], "k": [None, 3.0, None, None]},
    }


def test_a_plan_without_its_observation_is_an_error():
    with pytest.raises(RuntimeError, match="on_plan without on_observation"):
        PlannerTraceSink().on_plan(_call({}))


@pytest.mark.parametrize(("speed", "band"), [(0.0, "stopped"), (0.49, "stopped"), (0.5, "slow"), (4.99, "slow"), (5.0, "cruising")])
def test_speed_bands(speed, band):
    assert speed_band(speed) == band


def test_scalars_are_grouped_by_command_and_speed_band():
    a = {"command": ["left", "left", "left", "forward"], "speed": [0.0, 0.1, 6.0, 2.0],
         "info": {"alpha": [0.2, 0.4, 0.9, None]}}
    b = {"command": ["left"], "speed": [7.0], "info": {"alpha": [0.7]}}
    groups = info_by_situation([a, b], "alpha")
    assert groups.keys() == {"left"}  # forward reported no α
    left = groups["left"]
    assert list(left) == ["all", "stopped", "cruising"]
    assert left["all"] == pytest.approx({"calls": 4, "mean": 0.55, "sd": np.std([0.2, 0.4, 0.9, 0.7])})
    assert left["stopped"] == pytest.approx({"calls": 2, "mean": 0.3, "sd": 0.1})
    assert left["cruising"] == pytest.approx({"calls": 2, "mean": 0.8, "sd": 0.1})


def test_a_summary_has_planner_info_only_when_traced():
    traced = {"planner_trace": {"command": ["right"], "speed": [1.0], "info": {"alpha": [0.5]}}}
    assert planner_info([{"seed": 0}]) == {}
    assert planner_info([traced, {"seed": 1}]) == {
        "planner_info": {"alpha": {"right": {"all": {"calls": 1, "mean": 0.5, "sd": 0.0}, "slow": {"calls": 1, "mean": 0.5, "sd": 0.0}}}}
    }
