"""Gymnasium environments over the closed loop.

An action is a plan: 10 ego-frame waypoints (x forward, y left; m) at 0.5 s spacing; one
``step`` tracks it for one planner interval. Observations are a Dict of the sensor-like BEV
raster, the ego status vector and the driving command (what a non-privileged planner sees).

    import gymnasium as gym
    env = gym.make("map_sim.envs:map_sim/Intersection-v1")   # imports and registers

Reward: route progress in this step as a fraction of the route length, minus 1 on a
collision or leaving the road; episodes terminate on route end, collision or off-road and
truncate at the time limit.

Episodes are drawn from one split of the scenario (``split="train"`` by default, as an env is
for training; ``gym.make(..., split="dev")`` for evaluation): ``reset(seed=k)`` runs the
split's k-th episode, and ``info["seed"]`` is its episode seed, the one ``map-sim bench``
would name. A replay (``map_sim/SpdReplay-v1``) needs its SPD root:
``gym.make(..., scenario_options={"spd_root": ROOT}, split="dev")``, and its k-th episode is
the split's k-th sequence, counting on from the first past the last.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from map_sim import events
from map_sim.events import Termination
from map_sim.policy import WAYPOINT_LIMIT_M
from map_sim.rollout import ClosedLoop, RunConfig
from map_sim.scenarios import get_scenario, scenario_ids
from map_sim.types import PLAN_STEPS, Observation, Plan

# speed m/s, accel_lon, accel_lat m/s², yaw_rate rad/s, heading rad: physical bounds.
EGO_STATUS_LOW = np.array([0.0, -100.0, -100.0, -20.0, -np.pi], np.float32)
EGO_STATUS_HIGH = np.array([100.0, 100.0, 100.0, 20.0, np.pi], np.float32)


def gym_id(scenario_id: str) -> str:
    """``intersection-v1`` -> ``map_sim/Intersection-v1``."""
    name, version = scenario_id.rsplit("-v", 1)
    return f"map_sim/{name.title().replace('-', '')}-v{version}"


def replay_sequence_count(spec, split: str) -> int | None:
    """How many sequences a replay scenario's ``split`` has (its k-th episode wraps around
    them, as a split's seeds do), or None for a simulated scenario; ValueError without a root."""
    if "spd_root" not in spec.options:
        return None
    root = spec.env_config.get("spd_root")
    if not root:
        raise ValueError(f"scenario {spec.id} replays an SPD root: gym.make(..., scenario_options={{'spd_root': ROOT}})")
    from map_sim.backends.replay import split_sequences

    count = len(split_sequences(spec)[split])
    if not count:
        raise ValueError(f"{root} has no {split} sequences (the split of each is in its splits.json)")
    return count


class MapSimEnv(gym.Env):
    """One map-sim scenario as a Gymnasium env (see module docstring)."""

    metadata = {"render_modes": []}

    def __init__(
        self, scenario: str = "intersection", config: RunConfig | None = None, split: str = "train",
        scenario_options: dict | None = None,
    ) -> None:
        self.scenario = get_scenario(scenario).with_options(scenario_options or {})
        self.split = self.scenario.split(split)
        self._episodes = replay_sequence_count(self.scenario, split)
        self.run_config = config or RunConfig()
        self.loop = ClosedLoop(self.scenario, self.run_config)
        grid = self.run_config.observation.grid
        channels = len(self.run_config.observation.channels)
        self.observation_space = spaces.Dict(
            {
                "bev": spaces.Box(0, 255, (channels, grid.size, grid.size), np.uint8),
                "ego_status": spaces.Box(EGO_STATUS_LOW, EGO_STATUS_HIGH, dtype=np.float32),
                "command": spaces.Discrete(3),
            }
        )
        self.action_space = spaces.Box(-WAYPOINT_LIMIT_M, WAYPOINT_LIMIT_M, (PLAN_STEPS, 2), np.float32)
        self._progress = 0.0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        # The episode comes from the env's generator, so reset(seed=s) fixes the episode and
        # later reset() calls continue a reproducible sequence; either way it is an episode of
        # the env's split (reset(seed=k) is the split's k-th episode).
        k = int(self.np_random.integers(0, 2**31 - 1)) if seed is None else int(seed)
        episode_seed = self.split.nth_seed(k % self._episodes if self._episodes else k)
        self.loop.reset(episode_seed)
        self._progress = self._route_progress()
        obs = self.loop.observe(privileged=False)
        return self._to_gym(obs), {"seed": episode_seed, "split": self.split.name, "scenario": self.scenario.id}

    def step(self, action):
        if self.loop.context is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        plan = Plan(np.asarray(action, dtype=np.float64))
        termination = self.loop.advance(plan)
        progress = self._route_progress()
        route_length = self.loop.context.route.length
        reward = (progress - self._progress) / route_length
        self._progress = progress
        if termination in (Termination.COLLISION, Termination.OFFROAD):
            reward -= 1.0
        obs = self.loop.observe(privileged=False)
        call = self.loop.last_plan_call
        info = {"termination": termination, "plan_invalid": call.invalid, "plan_problem": call.reason}
        if self.loop.error:
            info["error"] = self.loop.error
        ended = Termination(termination) if termination else None
        return self._to_gym(obs), float(reward), bool(ended and ended.terminates), bool(ended and not ended.terminates), info

    def close(self) -> None:
        self.loop.close()

    def _route_progress(self) -> float:
        return float(events.route_progress_m(self.loop.context.route, self.loop.history[-1].ego.xy)[0])

    @staticmethod
    def _to_gym(obs: Observation) -> dict:
        status = np.clip(obs.can_bus.vector(), EGO_STATUS_LOW, EGO_STATUS_HIGH)
        return {"bev": obs.bev, "ego_status": status, "command": int(obs.command)}


def register_envs() -> list[str]:
    """Register one env per scenario id (idempotent); returns the Gymnasium ids."""
    ids = []
    for sid in scenario_ids():
        env_id = gym_id(sid)
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point="map_sim.envs:MapSimEnv", kwargs={"scenario": sid})
        ids.append(env_id)
    return ids


register_envs()
