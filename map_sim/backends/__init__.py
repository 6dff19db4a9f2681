"""Simulator backends. Each adapter is the only module that imports its simulator."""

from __future__ import annotations

from typing import Protocol

from map_sim.registry import UnknownNameError, load_entry_point
from map_sim.scenarios import ScenarioSpec
from map_sim.types import Control, ScenarioContext, WorldState


class BackendError(RuntimeError):
    """The simulator failed mid-episode (raised by ``Backend.step``). The closed loop ends the
    episode with termination ``backend_error`` and this message, keeping every frame so far;
    any other exception is a bug in our code and propagates."""


class Backend(Protocol):
    """A stateful simulator behind a snapshot interface.

    ``reset`` builds the scene for ``seed`` and returns the fixed context and the first state;
    ``step`` applies ``control`` to the ego for one simulator step (``context.sim_dt``) and
    returns the new state, or raises ``BackendError`` if the simulator failed. Returned
    objects never alias simulator state. ``pinned``: the ego follows a log whatever the
    control (open-loop scoring), so no event of the episode ends it. ``one_per_process``: only
    one instance can hold a simulation in a process (libsumo), so another must wait for it
    to be closed.
    """

    pinned: bool
    one_per_process: bool

    def reset(self, spec: ScenarioSpec, seed: int, sim_hz: float) -> tuple[ScenarioContext, WorldState]: ...

    def step(self, control: Control) -> WorldState: ...

    def close(self) -> None: ...


GROUP = "map_sim.backends"


def make_backend(spec: ScenarioSpec) -> Backend:
    """The backend registered (entry point group ``map_sim.backends``) under ``spec.backend``,
    imported on demand: a simulator is imported only by scenarios that use it."""
    try:
        factory = load_entry_point(GROUP, spec.backend)
    except UnknownNameError as error:
        raise ValueError(f"scenario {spec.id}: {error}") from None
    return factory()
