"""Simulator backends. Each adapter is the only module that imports its simulator."""

from __future__ import annotations

from typing import Protocol

from map_sim.scenarios import ScenarioSpec
from map_sim.types import Control, ScenarioContext, WorldState


class Backend(Protocol):
    """A stateful simulator behind a snapshot interface.

    ``reset`` builds the scene for ``seed`` and returns the fixed context and the first state;
    ``step`` applies ``control`` to the ego for one simulator step (``context.sim_dt``) and
    returns the new state. Returned objects never alias simulator state.
    """

    def reset(self, spec: ScenarioSpec, seed: int, sim_hz: float) -> tuple[ScenarioContext, WorldState]: ...

    def step(self, control: Control) -> WorldState: ...

    def close(self) -> None: ...


def make_backend(spec: ScenarioSpec) -> Backend:
    """The backend named by ``spec.backend``, imported on demand."""
    if spec.backend == "highway":
        from map_sim.backends.highway import HighwayBackend

        return HighwayBackend()
    raise ValueError(f"scenario {spec.id}: unknown backend {spec.backend!r}; valid: highway")
