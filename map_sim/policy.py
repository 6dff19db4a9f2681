"""The Policy protocol, plan validation, and lookup through the ``map_sim.policies`` group."""

from __future__ import annotations

import hashlib
import inspect
from functools import lru_cache
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from map_sim.registry import entry_point_names, load_entry_point
from map_sim.types import PLAN_DT, PLAN_STEPS, PLAN_TIMES, Observation, Plan

GROUP = "map_sim.policies"
WAYPOINT_LIMIT_M = 200.0  # |x|, |y| bound of a plan's waypoints: 5 s at 40 m/s, highway-env's top speed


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


@lru_cache(maxsize=64)
def _file_sha256(path: str, size: int, mtime_ns: int) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def file_sha256(path: str | Path) -> str:
    """SHA-256 of a file's bytes (cached while its size and modification time stay the same)."""
    st = Path(path).stat()
    return _file_sha256(str(Path(path).resolve()), st.st_size, st.st_mtime_ns)


def policy_label(name: str, checkpoint: str | Path | None = None, sha256: str | None = None) -> str:
    """A run's policy name: ``NAME``, or ``NAME@STEM-HASH8`` with a checkpoint, identified by
    its content (two different files called ``x.safetensors`` are two names; the same bytes
    under two names are one hash)."""
    if checkpoint is None:
        return name
    return f"{name}@{Path(checkpoint).stem}-{(sha256 or file_sha256(checkpoint))[:8]}"


def make_policy(name: str, checkpoint: str | Path | None = None, **kwargs) -> Policy:
    """Instantiate a registered policy (imported only now); unknown names list the valid ones.

    With ``checkpoint`` (learned policies only) the policy loads those weights instead of the
    shipped ones and is named by ``policy_label`` so its results are never mixed with another
    checkpoint's."""
    factory = load_entry_point(GROUP, name)
    if checkpoint is None:
        return factory(**kwargs)
    if "checkpoint" not in inspect.signature(factory).parameters:
        raise ValueError(f"policy {name!r} loads no checkpoint")
    if not Path(checkpoint).is_file():
        raise FileNotFoundError(f"{checkpoint}: no such checkpoint")
    policy = factory(checkpoint=checkpoint, **kwargs)
    policy.name = policy_label(name, checkpoint)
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
    if np.abs(wp).max() > WAYPOINT_LIMIT_M:
        return f"waypoints beyond ±{WAYPOINT_LIMIT_M:g} m"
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
