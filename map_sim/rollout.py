"""The closed loop: observation -> policy -> plan -> tracker -> simulator, logged per step.

``ClosedLoop`` owns one episode's state and advances it one planner interval at a time;
``run_episode`` is the whole loop for a Policy. The Gymnasium env drives the same
``ClosedLoop`` with actions, so there is exactly one place where the simulator is stepped.
"""

from __future__ import annotations

import time as _time
from dataclasses import dataclass, field, replace

import numpy as np

from map_sim.backends import Backend, make_backend
from map_sim.control import TrackerConfig, WorldPlan, track
from map_sim.geometry import box_corners, boxes_overlap, project_to_polyline
from map_sim.observe.builder import ObservationBuilder, ObservationConfig
from map_sim.policy import Policy, fallback_plan, plan_problem
from map_sim.scenarios import ScenarioSpec
from map_sim.types import EpisodeLog, Frame, Observation, Plan, PlanCall, ScenarioContext, WorldState

COLLISION_MODES = ("end", "continue")
ROUTE_END_TOLERANCE_M = 1.0


@dataclass(frozen=True)
class RunConfig:
    """How an episode is run. ``time_limit_s`` None keeps the scenario's; ``plan_budget_ms``
    is the planner latency over which a call counts as over budget."""

    sim_hz: int = 10
    plan_hz: float = 2.0
    on_collision: str = "end"
    time_limit_s: float | None = None
    plan_budget_ms: float = 100.0
    observation: ObservationConfig = field(default_factory=ObservationConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)

    def __post_init__(self) -> None:
        if not (isinstance(self.sim_hz, int) and self.sim_hz >= 1):
            raise ValueError(f"sim_hz must be a positive integer, got {self.sim_hz!r}")
        if not self.plan_hz > 0:
            raise ValueError(f"plan_hz must be > 0, got {self.plan_hz!r}")
        ratio = self.sim_hz / self.plan_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(f"sim_hz ({self.sim_hz}) must be a whole multiple of plan_hz ({self.plan_hz})")
        if self.on_collision not in COLLISION_MODES:
            raise ValueError(f"on_collision must be one of {COLLISION_MODES}, got {self.on_collision!r}")
        if self.time_limit_s is not None and not self.time_limit_s > 0:
            raise ValueError(f"time_limit_s must be > 0, got {self.time_limit_s!r}")

    @property
    def steps_per_plan(self) -> int:
        return int(round(self.sim_hz / self.plan_hz))


def ego_collides(world: WorldState) -> bool:
    """Whether the ego box overlaps any agent box in ``world`` (separating-axis test)."""
    a, e = world.agents, world.ego
    # Only boxes whose circumcircles meet can overlap: a cheap filter before the polygon test.
    reach = (np.hypot(e.length, e.width) + np.hypot(a.length, a.width)) / 2
    near = a.valid & (np.hypot(*(a.xy - e.xy).T) <= reach)
    if not near.any():
        return False
    ego = box_corners(e.xy, e.heading, e.length, e.width)
    return bool(boxes_overlap(ego[None], a.corners()[near]).any())


class ClosedLoop:
    """One episode's simulation, advanced a planner interval at a time."""

    def __init__(self, spec: ScenarioSpec, config: RunConfig | None = None, backend: Backend | None = None) -> None:
        self.spec = spec
        self.config = config or RunConfig()
        self.backend = backend or make_backend(spec)
        self.builder = ObservationBuilder(self.config.observation)
        self.context: ScenarioContext | None = None
        self.termination = ""

    def reset(self, seed: int) -> None:
        context, world = self.backend.reset(self.spec, seed, self.config.sim_hz)
        if self.config.time_limit_s is not None:
            context = replace(context, time_limit_s=self.config.time_limit_s)
        self.context = context
        self.builder.reset(context)
        self.history: list[WorldState] = [world]
        self.frames: list[Frame] = [Frame(world, None)]
        self.termination = ""

    def observe(self, privileged: bool) -> Observation:
        return self.builder.build(self.history, privileged=privileged)

    def advance(self, plan: object, latency_ms: float = 0.0) -> str:
        """Track ``plan`` for one planner interval; returns the termination reason or ""."""
        if self.termination:
            raise RuntimeError(f"episode already ended ({self.termination})")
        world = self.history[-1]
        problem = plan_problem(plan)
        used: Plan = fallback_plan(world.ego.speed) if problem else plan  # type: ignore[assignment]
        call = PlanCall(used, float(latency_ms), bool(problem), problem)
        self.last_plan_call = call
        anchored = WorldPlan.from_plan(used, world.ego, world.time)
        for _ in range(self.config.steps_per_plan):
            control = track(anchored, self.history[-1].ego, self.history[-1].time, self.config.tracker)
            world = self.backend.step(control)
            self.history.append(world)
            self.frames.append(Frame(world, control, call))
            call = None
            self.termination = self._termination(world)
            if self.termination:
                break
        return self.termination

    def _termination(self, world: WorldState) -> str:
        ctx = self.context
        if self.config.on_collision == "end" and ego_collides(world):
            return "collision"
        if not self.builder.raster.sample(world.ego.xy[None])[0] & 1:  # centre off the drivable area
            return "offroad"
        s, _ = project_to_polyline(world.ego.xy[None], ctx.route.centreline, ctx.route.s)
        if s[0] >= ctx.route.length - ROUTE_END_TOLERANCE_M:
            return "route_end"
        if world.time >= ctx.time_limit_s - 1e-9:
            return "time_limit"
        return ""

    def log(self, policy: str) -> EpisodeLog:
        return EpisodeLog(
            self.context, policy, tuple(self.frames), self.termination or "running", self.config.plan_budget_ms
        )

    def close(self) -> None:
        self.backend.close()


def run_episode(
    spec: ScenarioSpec,
    policy: Policy,
    seed: int,
    config: RunConfig | None = None,
    loop: ClosedLoop | None = None,
) -> EpisodeLog:
    """Run ``policy`` on ``spec`` for one seeded episode and return its log.

    Pass ``loop`` to reuse a simulator across episodes (its backend is kept warm).
    """
    loop = loop or ClosedLoop(spec, config)
    loop.reset(seed)
    policy.reset(seed)
    while True:
        observation = loop.observe(policy.needs_privileged)
        start = _time.perf_counter()
        plan = policy.act(observation)
        latency_ms = (_time.perf_counter() - start) * 1e3
        if loop.advance(plan, latency_ms):
            return loop.log(policy.name)
