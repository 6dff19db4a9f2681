"""What a planner did at each call, kept beside the episode's record: the command and speed it
was given and the scalars it reported in ``Plan.info`` (MAP's fusion weight ``alpha``), so a
question such as "how does MAP weigh its map query when turning left?" is answered from the
results files without recording the episode.

A trace is a dict of equal-length lists, one entry per planner call: ``time`` (s), ``command``
(its name), ``speed`` (m/s, the CAN bus's), ``invalid`` (the plan was rejected and a fallback
followed), and ``info``, ``{name: [value or None]}`` for every finite float scalar any call
reported (None at calls that did not report it, or whose plan was rejected).
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

from map_sim.sinks import EpisodeSink
from map_sim.types import COMMAND_NAMES, Observation, PlanCall

# Speed bands (m/s) that split a trace by situation: stopped or creeping, slow, cruising.
SPEED_BANDS = (("stopped", 0.0, 0.5), ("slow", 0.5, 5.0), ("cruising", 5.0, math.inf))


def _scalars(info: dict) -> dict[str, float]:
    out = {}
    for name, value in info.items():
        if isinstance(value, (float, int, np.floating, np.integer)) and not isinstance(value, bool):
            if math.isfinite(float(value)):
                out[name] = float(value)
    return out


class PlannerTraceSink(EpisodeSink):
    """Collects the trace of one episode (``result()``: the dict described above)."""

    def __init__(self) -> None:
        self._pending: Observation | None = None
        self._rows: list[tuple[float, str, float, bool, dict[str, float]]] = []

    def on_reset(self, context, world) -> None:
        self._pending, self._rows = None, []

    def on_observation(self, observation: Observation) -> None:
        self._pending = observation

    def on_plan(self, call: PlanCall) -> None:
        obs = self._pending
        if obs is None:
            raise RuntimeError("on_plan without on_observation: the closed loop calls them in pairs")
        self._pending = None
        scalars = {} if call.invalid else _scalars(call.plan.info)
        self._rows.append((float(obs.time), COMMAND_NAMES[obs.command], float(obs.can_bus.speed), call.invalid, scalars))

    def result(self) -> dict:
        names = sorted({name for *_, scalars in self._rows for name in scalars})
        return {
            "time": [r[0] for r in self._rows],
            "command": [r[1] for r in self._rows],
            "speed": [r[2] for r in self._rows],
            "invalid": [r[3] for r in self._rows],
            "info": {name: [r[4].get(name) for r in self._rows] for name in names},
        }


def speed_band(speed: float) -> str:
    return next(name for name, lo, hi in SPEED_BANDS if lo <= speed < hi)


def info_by_situation(traces: list[dict], name: str) -> dict[str, dict[str, dict]]:
    """``{command: {speed band or "all": {"calls", "mean", "sd"}}}`` of the scalar ``name``
    over every call of ``traces`` that reported it; commands and bands without one are left
    out. ``sd`` is the population standard deviation over calls."""
    groups: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    for trace in traces:
        for command, speed, value in zip(trace["command"], trace["speed"], trace["info"].get(name, ())):
            if value is not None:
                groups[command]["all"].append(value)
                groups[command][speed_band(speed)].append(value)
    order = ["all", *(band for band, *_ in SPEED_BANDS)]
    return {
        command: {
            band: {"calls": len(v), "mean": float(np.mean(v)), "sd": float(np.std(v))}
            for band in order
            if (v := bands.get(band))
        }
        for command, bands in sorted(groups.items())
    }
