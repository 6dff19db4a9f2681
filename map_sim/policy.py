"""The Policy protocol, plan validation, and lookup through the ``map_sim.policies`` group."""

from __future__ import annotations

import inspect
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from map_sim.registry import entry_point_names, load_entry_point
from map_sim.types import PLAN_DT, PLAN_STEPS, PLAN_TIMES, Observation, Plan

GROUP = "map_sim.policies"


@runtime_checkable
class Policy(Protocol):
    """A planner: observation in, 10-waypoint ego-frame plan out.

    ``needs_privileged`` asks the harness to attach ground truth (``Observation.privileged``);
    a policy that sets it is a privileged baseline, not a fair competitor. ``reset`` is called
    with the episode seed before the first ``act``.
    """

    name: str
    needs_privileged: bool

    def reset(self, seed: int) -> None: ...

    def act(self, observation: Observation) -> Plan: ...


def policy_names() -> list[str]:
    return entry_point_names(GROUP)


def make_policy(name: str, checkpoint: str | Path | None = None, **kwargs) -> Policy:
    """Instantiate a registered policy (imported only now); unknown names list the valid ones.

    With ``checkpoint`` (learned policies only) the policy loads those weights instead of the
    shipped ones and is named ``NAME@FILE`` so its results are never mixed with the shipped
    checkpoint's."""
    factory = load_entry_point(GROUP, name)
    if checkpoint is None:
        return factory(**kwargs)
    if "checkpoint" not in inspect.signature(factory).parameters:
        raise ValueError(f"policy {name!r} loads no checkpoint")
    policy = factory(checkpoint=checkpoint, **kwargs)
    policy.name = f"{name}@{Path(checkpoint).name}"
    return policy


def plan_problem(plan: object) -> str:
    """Why ``plan`` cannot be tracked, or "" if it can."""
    if not isinstance(plan, Plan):
        return f"expected a Plan, got {type(plan).__name__}"
    wp = np.asarray(plan.waypoints)
    if wp.shape != (PLAN_STEPS, 2):
        return f"waypoints shape {wp.shape}, expected {(PLAN_STEPS, 2)}"
    if not np.issubdtype(wp.dtype, np.number):
        return f"waypoints dtype {wp.dtype} is not numeric"
    if not np.isfinite(wp).all():
        return "waypoints contain NaN or inf"
    if not np.isclose(plan.dt, PLAN_DT):
        return f"plan dt {plan.dt}, expected {PLAN_DT}"
    return ""


def fallback_plan(speed: float, decel: float = 3.0) -> Plan:
    """Straight-ahead braking at ``decel`` m/s² from ``speed``: what replaces a rejected plan."""
    tt = np.minimum(PLAN_TIMES, speed / decel)  # stopped from then on
    x = speed * tt - 0.5 * decel * tt**2
    return Plan(np.stack([x, np.zeros_like(x)], -1), info={"fallback": True})


def check_policy(policy: object, observation: Observation, seed: int = 0) -> Plan:
    """Raise with a clear message unless ``policy`` honours the protocol on ``observation``."""
    for attr in ("name", "needs_privileged", "reset", "act"):
        if not hasattr(policy, attr):
            raise TypeError(f"{type(policy).__name__} lacks Policy.{attr}")
    if not isinstance(policy.needs_privileged, bool):
        raise TypeError(f"{policy.name}: needs_privileged must be a bool")
    if policy.needs_privileged and observation.privileged is None:
        raise ValueError(f"{policy.name} needs privileged data but the observation has none")
    policy.reset(seed)
    plan = policy.act(observation)
    problem = plan_problem(plan)
    if problem:
        raise ValueError(f"{policy.name}: invalid plan: {problem}")
    return plan
