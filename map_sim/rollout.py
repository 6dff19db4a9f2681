"""The closed loop: observation -> policy -> plan -> tracker -> simulator, logged per step.

``ClosedLoop`` owns one episode's state and advances it one planner interval at a time;
``run_episode`` is the whole loop for a Policy. The Gymnasium env drives the same
``ClosedLoop`` with actions, so there is exactly one place where the simulator is stepped.
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, field, replace

from map_sim import events
from map_sim.backends import Backend, BackendError, make_backend
from map_sim.control import TrackerConfig, WorldPlan, track
from map_sim.observe.builder import ObservationBuilder, ObservationConfig
from map_sim.policy import Policy, fallback_plan, plan_problem
from map_sim.scenarios import ScenarioSpec
from map_sim.sinks import EpisodeSink
from map_sim.types import EpisodeLog, Frame, Observation, Plan, PlanCall, ScenarioContext, WorldState

COLLISION_MODES = ("end", "continue")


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
        if not (self.plan_hz > 0 and math.isfinite(self.plan_hz)):
            raise ValueError(f"plan_hz must be a finite number > 0, got {self.plan_hz!r}")
        ratio = self.sim_hz / self.plan_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(f"sim_hz ({self.sim_hz}) must be a whole multiple of plan_hz ({self.plan_hz})")
        if self.on_collision not in COLLISION_MODES:
            raise ValueError(f"on_collision must be one of {COLLISION_MODES}, got {self.on_collision!r}")
        if self.time_limit_s is not None and not (self.time_limit_s > 0 and math.isfinite(self.time_limit_s)):
            raise ValueError(f"time_limit_s must be a finite number > 0, got {self.time_limit_s!r}")

    @property
    def steps_per_plan(self) -> int:
        return int(round(self.sim_hz / self.plan_hz))


class ClosedLoop:
    """One episode's simulation, advanced a planner interval at a time."""

    def __init__(self, spec: ScenarioSpec, config: RunConfig | None = None, backend: Backend | None = None) -> None:
        self.spec = spec
        self.config = config or RunConfig()
        self.backend = backend or make_backend(spec)
        self.builder = ObservationBuilder(self.config.observation)
        self.context: ScenarioContext | None = None
        self.history: list[WorldState] = []
        self.termination = ""
        self.error = ""  # the simulator's message when the episode ended with backend_error

    def reset(self, seed: int) -> None:
        context, world = self.backend.reset(self.spec, seed, self.config.sim_hz)
        if self.config.time_limit_s is not None:
            context = replace(context, time_limit_s=self.config.time_limit_s)
        self.context = context
        self.builder.reset(context)
        self.history: list[WorldState] = [world]
        self.frames: list[Frame] = [Frame(world, None)]
        self.termination = ""
        self.error = ""

    def observe(self, privileged: bool) -> Observation:
        if not self.history:
            raise RuntimeError("observe() before reset()")
        return self.builder.build(self.history, privileged=privileged)

    def advance(
        self, plan: object, latency_ms: float = 0.0, sinks: tuple[EpisodeSink, ...] = (), steps: int | None = None
    ) -> str:
        """Track ``plan`` for one planner interval (or ``steps`` simulator steps, 0 to only
        record the call); returns the termination reason or "".

        A plan that cannot be tracked (``plan_problem``) is replaced by the braking fallback
        and the call marked invalid. ``sinks`` see the plan call and every frame. A simulator
        failure (``BackendError``) ends the episode as ``backend_error`` with its message in
        ``error``; the frames before it are kept. On a backend that pins the ego to a log
        (``pinned``, open-loop scoring) no collision, off-road or route end ends the episode."""
        if not self.history:
            raise RuntimeError("advance() before reset()")
        if self.termination:
            raise RuntimeError(f"episode already ended ({self.termination})")
        world = self.history[-1]
        problem = plan_problem(plan)
        used: Plan = fallback_plan(world.ego.speed) if problem else plan  # type: ignore[assignment]
        call = PlanCall(used, float(latency_ms), bool(problem), problem, world.time, world.ego)
        self.last_plan_call = call
        for sink in sinks:
            sink.on_plan(call)
        anchored = WorldPlan.from_plan(used, world.ego, world.time)
        ctx, collisions_end = self.context, self.config.on_collision == "end"
        pinned = self.backend.pinned
        for _ in range(self.config.steps_per_plan if steps is None else steps):
            control = track(anchored, self.history[-1].ego, self.history[-1].time, self.config.tracker)
            try:
                world = self.backend.step(control)
            except BackendError as error:
                self.termination, self.error = events.Termination.BACKEND_ERROR.value, str(error)
                break
            frame = Frame(world, control, call)
            self.history.append(world)
            self.frames.append(frame)
            for sink in sinks:
                sink.on_frame(frame)
            call = None
            ended = None if pinned else events.termination(world, ctx.road_map, ctx.route, ctx.time_limit_s, collisions_end)
            if ended is not None:
                self.termination = ended.value
                break
        return self.termination

    def log(self, policy: str) -> EpisodeLog:
        link = self.builder.link
        return EpisodeLog(
            self.context, policy, tuple(self.frames), self.termination or "running", self.config.plan_budget_ms, self.error,
            link.traffic(self.history) if link is not None else None,
        )

    def close(self) -> None:
        self.backend.close()


def timed_act(policy: Policy, observation: Observation) -> tuple[object, float]:
    """The policy's plan for ``observation`` and the wall time (ms) it took."""
    start = _time.perf_counter()
    plan = policy.act(observation)
    return plan, (_time.perf_counter() - start) * 1e3


def run_episode(
    spec: ScenarioSpec,
    policy: Policy,
    seed: int,
    config: RunConfig | None = None,
    loop: ClosedLoop | None = None,
    sinks: tuple[EpisodeSink, ...] = (),
) -> EpisodeLog:
    """Run ``policy`` on ``spec`` for one seeded episode and return its log.

    Pass ``loop`` to reuse a simulator across episodes (its backend is kept warm); without
    one, the episode's own simulator is closed when it ends (SUMO allows one per process).
    ``sinks`` see the episode as it runs (``map_sim.sinks``); the policy sees ground truth only
    if it asked for it, whatever the sinks need.
    """
    if loop is None:
        loop = ClosedLoop(spec, config)
        try:
            return run_episode(spec, policy, seed, config, loop, sinks)
        finally:
            loop.close()
    loop.reset(seed)
    policy.reset(seed)
    sinks = tuple(sinks)
    for sink in sinks:
        sink.on_reset(loop.context, loop.history[-1])
    privileged = policy.needs_privileged or any(s.needs_privileged for s in sinks)
    while True:
        observation = loop.observe(privileged)
        for sink in sinks:
            sink.on_observation(observation)
        if not policy.needs_privileged:
            observation = replace(observation, privileged=None)
        plan, latency_ms = timed_act(policy, observation)
        if loop.advance(plan, latency_ms, sinks):
            log = loop.log(policy.name)
            for sink in sinks:
                sink.on_end(log)
            return log
