"""Metrics: a registry of pure functions over episode logs, their aggregation, and the
open-loop planning measures (``open_loop``) shared by simulator logs and DAIR-V2X replays."""

from map_sim.metrics.open_loop import challenge_score

__all__ = ["challenge_score"]
