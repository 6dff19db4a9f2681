"""Per-step sinks: consumers that see inside the closed loop without wrapping the policy.

``run_episode(..., sinks=...)`` calls every sink, in order, with

- ``on_reset(context, world)`` once the scene is built (``context.seed`` is the episode seed);
- ``on_observation(observation)`` at each planner call, *before* the policy acts. A sink with
  ``needs_privileged`` gets the observation with ground truth attached, while the policy still
  gets it only if it asked (``Policy.needs_privileged``): a labeller that needs the exact map
  never leaks it to the planner it labels for;
- ``on_plan(call)`` with the PlanCall the tracker will follow (its ``time`` and ``ego`` give
  the pose the plan was issued at);
- ``on_frame(frame)`` after every simulator step;
- ``on_end(log)`` with the finished EpisodeLog.

``result()`` is what the sink produced (samples, a file path, …), handed back to whoever ran
the episode; it must pickle, since it may come back from a worker process. Sinks never feed
anything back into the loop.
"""

from __future__ import annotations

from typing import Any

from map_sim.types import EpisodeLog, Frame, Observation, PlanCall, ScenarioContext, WorldState


class EpisodeSink:
    """A sink that does nothing; subclasses override the calls they need."""

    needs_privileged: bool = False

    def on_reset(self, context: ScenarioContext, world: WorldState) -> None:
        pass

    def on_observation(self, observation: Observation) -> None:
        pass

    def on_plan(self, call: PlanCall) -> None:
        pass

    def on_frame(self, frame: Frame) -> None:
        pass

    def on_end(self, log: EpisodeLog) -> None:
        pass

    def result(self) -> Any:
        return None
