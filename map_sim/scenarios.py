"""Scenario specs with versioned ids, and the registry that resolves them.

Specs are plain data; a backend turns one into a running simulation. Built-in specs are
registered through the ``map_sim.scenarios`` entry-point group like third-party ones.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Mapping

from map_sim.registry import entry_point_names, load_entry_point, unknown_name_error

GROUP = "map_sim.scenarios"


@dataclass(frozen=True)
class RouteSpec:
    """How the ego's route is built from the road network.

    ``destinations``: candidate final nodes, one drawn by the episode seed; the route follows
    the network's shortest path from the ego's lane. ``lane_index``: lane to follow on
    multi-lane edges (None keeps the ego's). ``end_offset_m``: where the route ends along its
    final edge; ``length_m``: cap on the total route length.
    """

    destinations: tuple[str, ...] = ()
    lane_index: int | None = None
    end_offset_m: float | None = None
    length_m: float | None = None


@dataclass(frozen=True)
class ScenarioSpec:
    """A scenario: backend, environment, route, time limit and backend settings."""

    name: str
    version: int
    backend: str
    env: str
    description: str
    duration_s: float
    route: RouteSpec
    env_config: Mapping[str, object] = field(default_factory=dict)

    @property
    def id(self) -> str:
        return f"{self.name}-v{self.version}"


INTERSECTION_V1 = ScenarioSpec(
    name="intersection",
    version=1,
    backend="highway",
    env="intersection",
    description="4-way unsignalised intersection, IDM traffic; left/straight/right by seed",
    duration_s=30.0,
    route=RouteSpec(destinations=("o1", "o2", "o3"), end_offset_m=30.0),
)
ROUNDABOUT_V1 = ScenarioSpec(
    name="roundabout",
    version=1,
    backend="highway",
    env="roundabout",
    description="2-lane roundabout with entering and circulating traffic; exit by seed",
    duration_s=25.0,
    route=RouteSpec(destinations=("exr", "nxr", "wxr"), lane_index=1, end_offset_m=40.0),
)
MERGE_V1 = ScenarioSpec(
    name="merge",
    version=1,
    backend="highway",
    env="merge",
    description="2-lane road with a merging on-ramp",
    duration_s=20.0,
    route=RouteSpec(destinations=("d",), lane_index=1, end_offset_m=100.0),
)
HIGHWAY_V1 = ScenarioSpec(
    name="highway",
    version=1,
    backend="highway",
    env="highway",
    description="4-lane highway, dense IDM/MOBIL traffic; keep the lane for 500 m",
    duration_s=30.0,
    route=RouteSpec(destinations=("1",), length_m=500.0),
    env_config={"vehicles_count": 30},
)

_ID = re.compile(r"^(?P<name>.+)-v(?P<version>\d+)$")


def scenario_ids() -> list[str]:
    """Every registered versioned id, sorted."""
    return sorted(entry_point_names(GROUP))


def resolve_scenario_id(name: str) -> str:
    """A versioned id as given, or a bare name resolved to its newest version."""
    ids = scenario_ids()
    if name in ids:
        return name
    versions = [
        (int(m["version"]), i) for i in ids if (m := _ID.match(i)) and m["name"] == name
    ]
    if not versions:
        raise unknown_name_error("scenario", name, ids)
    return max(versions)[1]


def get_scenario(name: str) -> ScenarioSpec:
    """The spec for a versioned id or bare name; unknown names list the valid ones."""
    spec = load_entry_point(GROUP, resolve_scenario_id(name))
    if not isinstance(spec, ScenarioSpec):
        raise TypeError(f"entry point {name!r} in {GROUP} is not a ScenarioSpec")
    return spec
