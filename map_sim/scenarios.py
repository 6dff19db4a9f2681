"""Scenario specs with versioned ids, and the registry that resolves them.

Specs are plain data; a backend turns one into a running simulation. Built-in specs are
registered through the ``map_sim.scenarios`` entry-point group like third-party ones.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field, replace
from typing import Mapping

from map_sim.registry import entry_point_names, load_entry_point, unknown_name_error
from map_sim.v2x.units import RoadsideSpec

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


SPLIT_NAMES = ("train", "dev", "test")


@dataclass(frozen=True)
class Split:
    """A named set of (map id, seed) episodes: the seeds in ``seeds`` (ranges), the map of
    seed s the ``(s - start) % len(maps)``-th of ``maps`` counted from the start of its range,
    or the family's one fixed road where ``maps`` is None.

    Used for: ``train`` collecting and training; ``dev`` choosing recipes and debugging;
    ``test`` the reported numbers only (``../shared/spec/benchmark-protocol.md``).
    """

    name: str
    seeds: tuple[range, ...]
    maps: range | None = None

    def __contains__(self, seed: int) -> bool:
        return any(seed in r for r in self.seeds)

    @property
    def first_seed(self) -> int:
        return self.seeds[0].start

    @property
    def size(self) -> int:
        return sum(len(r) for r in self.seeds)

    def nth_seed(self, k: int) -> int:
        """The split's ``k``-th seed, counting on from the start once past the end."""
        k %= self.size
        for r in self.seeds:
            if k < len(r):
                return r[k]
            k -= len(r)
        raise AssertionError("unreachable")

    def map_id(self, seed: int) -> int | None:
        if self.maps is None:
            return None
        start = next(r.start for r in self.seeds if seed in r)
        return self.maps[(seed - start) % len(self.maps)]

    def describe(self) -> str:
        """E.g. ``seeds 200000–299999 on maps 2000–2099``."""
        seeds = ", ".join(f"{r.start}–{r.stop - 1}" for r in self.seeds)
        where = "the fixed map" if self.maps is None else f"maps {self.maps.start}–{self.maps.stop - 1}"
        return f"seeds {seeds} on {where}"


@dataclass(frozen=True)
class ScenarioSpec:
    """A scenario: backend, environment, route, time limit, backend settings and splits.

    ``options``: the ``env_config`` keys a run sets (``with_options``), for what is not fixed
    in code, like the SPD root a replay reads. ``maps``: the generator (a ``map_sim.maps.GENERATORS`` name) that draws the road for each
    episode's map id, or None for a fixed road. ``splits``: train / dev / test, disjoint in
    seeds and, for generated roads, in maps. ``roadside``: the roadside units it declares (one
    per junction of its map, ``map_sim.v2x.units``; for a replay, those its log's
    infrastructure side recorded, with this height and range), None for none.
    """

    name: str
    version: int
    backend: str
    env: str
    description: str
    duration_s: float
    route: RouteSpec
    splits: tuple[Split, ...]
    env_config: Mapping[str, object] = field(default_factory=dict)
    maps: str | None = None
    options: tuple[str, ...] = ()
    roadside: RoadsideSpec | None = None

    def with_options(self, options: Mapping[str, str]) -> ScenarioSpec:
        """This spec with ``options`` (keys of ``options`` the spec declares, e.g. spd-replay's
        SPD root) set in its ``env_config``; an undeclared key names the valid ones."""
        unknown = sorted(set(options) - set(self.options))
        if unknown:
            valid = f"valid: {', '.join(self.options)}" if self.options else "it takes none"
            raise ValueError(f"scenario {self.id} has no option {unknown[0]!r} ({valid})")
        return replace(self, env_config={**self.env_config, **options}) if options else self

    @property
    def id(self) -> str:
        return f"{self.name}-v{self.version}"

    def split(self, name: str) -> Split:
        """The split called ``name``; an unknown name lists the valid ones."""
        for split in self.splits:
            if split.name == name:
                return split
        raise ValueError(f"scenario {self.id} has no split {name!r}; valid: {', '.join(s.name for s in self.splits)}")

    def split_of(self, seed: int) -> Split:
        """The split seed ``seed`` belongs to; a seed in none names the splits."""
        for split in self.splits:
            if seed in split:
                return split
        ranges = "; ".join(f"{s.name}: {s.describe()}" for s in self.splits)
        raise ValueError(f"seed {seed} is in no split of {self.id} ({ranges})")

    def map_id(self, seed: int) -> int | None:
        """The map id episode ``seed`` drives on (None: the fixed road)."""
        return self.split_of(seed).map_id(seed) if self.maps is not None else None

    def split_seeds(self, split: str, first: int | None, count: int) -> list[int]:
        """``count`` consecutive seeds of ``split`` from ``first`` (default: the split's first
        seed); ValueError if any lies outside the split."""
        chosen = self.split(split)
        start = chosen.first_seed if first is None else first
        seeds = list(range(start, start + count))
        outside = [s for s in seeds if s not in chosen]
        if outside:
            raise ValueError(
                f"seeds {seeds[0]}–{seeds[-1]} are not all in the {split} split of {self.id} "
                f"({chosen.describe()}; first outside: {outside[0]})"
            )
        return seeds

    def count_splits(self, seeds: list[int]) -> dict[str, int]:
        """How many of ``seeds`` fall in each split (every seed must be in one)."""
        counts = {s.name: 0 for s in self.splits}
        for seed in seeds:
            counts[self.split_of(seed).name] += 1
        return {name: n for name, n in counts.items() if n}


def refuse_test_split(spec: ScenarioSpec, seeds: list[int], allow: bool, what: str) -> dict[str, int]:
    """Split counts of ``seeds``; ValueError if some are ``test`` episodes and ``allow`` is off
    (``what`` says who refuses: test episodes are for the reported numbers only)."""
    counts = spec.count_splits(seeds)
    if counts.get("test") and not allow:
        first = next(s for s in seeds if s in spec.split("test"))
        raise ValueError(
            f"{what} refuses test episodes ({counts['test']} of the seeds, first {first}, are in the test split of "
            f"{spec.id}); use train seeds ({spec.split('train').describe()}) or pass --allow-test-split"
        )
    return counts


# Fixed-road families: the seeds developed on (0–999, and 10000–19999 where the issue
# tracker debugged the expert) are dev; the recipes' collection seeds are train. Their test
# split shares the one road with training, so only the traffic is new.
FIXED_ROAD_SPLITS = (
    Split("train", (range(1000, 10000),)),
    Split("dev", (range(0, 1000), range(10000, 20000))),
    Split("test", (range(20000, 30000),)),
)
# Generated families: test maps are maps no train or dev episode drives on.
GENERATED_SPLITS = (
    Split("train", (range(0, 100000),), range(0, 500)),
    Split("dev", (range(100000, 200000),), range(1000, 1100)),
    Split("test", (range(200000, 300000),), range(2000, 2100)),
)


INTERSECTION_V1 = ScenarioSpec(
    name="intersection",
    version=1,
    backend="highway",
    env="intersection",
    description="4-way unsignalised intersection, IDM traffic; left/straight/right by seed",
    duration_s=30.0,
    route=RouteSpec(destinations=("o1", "o2", "o3"), end_offset_m=30.0),
    splits=FIXED_ROAD_SPLITS,
    roadside=RoadsideSpec(),
)
ROUNDABOUT_V1 = ScenarioSpec(
    name="roundabout",
    version=1,
    backend="highway",
    env="roundabout",
    description="2-lane roundabout with entering and circulating traffic; exit by seed",
    duration_s=25.0,
    route=RouteSpec(destinations=("exr", "nxr", "wxr"), lane_index=1, end_offset_m=40.0),
    splits=FIXED_ROAD_SPLITS,
)
MERGE_V1 = ScenarioSpec(
    name="merge",
    version=1,
    backend="highway",
    env="merge",
    description="2-lane road with a merging on-ramp",
    duration_s=20.0,
    route=RouteSpec(destinations=("d",), lane_index=1, end_offset_m=100.0),
    splits=FIXED_ROAD_SPLITS,
)
HIGHWAY_V1 = ScenarioSpec(
    name="highway",
    version=1,
    backend="highway",
    env="highway",
    description="4-lane highway, dense IDM/MOBIL traffic; keep the lane for 500 m",
    duration_s=30.0,
    route=RouteSpec(destinations=("1",), length_m=500.0),
    splits=FIXED_ROAD_SPLITS,
    env_config={"vehicles_count": 30},
)
INTERSECTION_V2 = ScenarioSpec(
    name="intersection",
    version=2,
    backend="highway",
    env="generated-intersection",
    description="generated 4-way unsignalised junctions (1-2 lanes, 3-4 m, skewed), IDM traffic; left/straight/right by seed",
    duration_s=30.0,
    route=RouteSpec(destinations=("o1", "o2", "o3"), end_offset_m=30.0),
    splits=GENERATED_SPLITS,
    maps="intersection",
    roadside=RoadsideSpec(),
)
ROUNDABOUT_V2 = ScenarioSpec(
    name="roundabout",
    version=2,
    backend="highway",
    env="generated-roundabout",
    description="generated roundabouts (radius 14-28 m, 1-2 ring lanes, skewed legs), circulating traffic; exit by seed",
    duration_s=40.0,  # the far exit is ~190 m of ring and legs at a curvature-capped ~7 m/s
    route=RouteSpec(destinations=("exr", "nxr", "wxr"), end_offset_m=40.0),
    splits=GENERATED_SPLITS,
    maps="roundabout",
)

SUMO_INTERSECTION_V1 = ScenarioSpec(
    name="sumo-intersection",
    version=1,
    backend="sumo",
    env="signalised-junction",
    description="generated signalised 3-/4-way junctions in SUMO (1-3 lanes, turn lanes, skew, crosswalks); right/straight/left by seed",
    duration_s=90.0,  # a red wait of up to one 100 s cycle's share, plus the drive
    route=RouteSpec(destinations=("r", "s", "l")),
    splits=GENERATED_SPLITS,
    maps="signalised-junction",
    roadside=RoadsideSpec(),
)

SUMO_ARTERIAL_V1 = ScenarioSpec(
    name="sumo-arterial",
    version=1,
    backend="sumo",
    env="signalised-arterial",
    description="generated arterials of 2-3 signalised junctions in SUMO, entered from the west; straight through, then right/straight/left at the last",
    duration_s=150.0,  # up to ~400 m with a red wait at each junction
    route=RouteSpec(destinations=("r", "s", "l")),
    splits=GENERATED_SPLITS,
    maps="signalised-arterial",
    roadside=RoadsideSpec(),
)

# Replayed logs: an SPD root's sequences are split by the file its exporter wrote beside them
# (``map_sim.dair.splits``); the k-th seed of a split replays that split's k-th sequence.
SPD_SPLITS = (
    Split("train", (range(0, 100000),)),
    Split("dev", (range(100000, 200000),)),
    Split("test", (range(200000, 300000),)),
)
SPD_REPLAY_V1 = ScenarioSpec(
    name="spd-replay",
    version=1,
    backend="replay",
    env="spd",
    description="V2X-Seq-SPD sequences closed loop: the ego from its logged start, the others from the log (--agents log) or IDM-reactive (--agents reactive)",
    duration_s=0.0,  # each sequence's own: the log's length plus one second
    route=RouteSpec(),
    splits=SPD_SPLITS,
    env_config={"spd_root": "", "agents": "log", "sequences": ""},  # sequences: comma-separated ids, "" = all
    options=("spd_root", "agents", "sequences"),
    # the units are the replayed root's infrastructure side, at their recorded poses; the log
    # has no height or range, so these are the generated scenes' defaults
    roadside=RoadsideSpec(),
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
