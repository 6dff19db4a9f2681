"""What an episode's link cost and carried, per second of simulated time: the closed-loop
counterpart of the paper's transmission-cost column (bytes per second)."""

from __future__ import annotations

import numpy as np

from map_sim.types import EpisodeLog
from map_sim.v2x.channel import DROP_REASONS


def v2x_accounting(log: EpisodeLog) -> dict:
    """``{"v2x": {...}}`` for an episode run with cooperation, ``{}`` without: the payload, the
    units, messages offered, ``sent_bytes_per_s`` (on air: all but bandwidth drops) and
    ``received_bytes_per_s`` (arrived by the episode's end) over its frames' duration (a unit
    sending S bytes every frame sends S · sim_hz bytes/s), the
    drops by reason, and ``received_fraction`` of the messages offered."""
    traffic = log.v2x
    if traffic is None:
        return {}
    end = float(log.times[-1])
    duration = len(log.frames) * log.dt  # a message per frame: each covers one frame's interval
    every = [d for unit in traffic.deliveries for d in unit]
    received = [d for d in every if d.received and d.arrival_s <= end + 1e-9]
    return {
        "v2x": {
            "payload": traffic.payload,
            "units": list(traffic.units),
            "messages": len(every),
            "sent_bytes_per_s": sum(d.size_bytes for d in every if d.on_air) / duration,
            "received_bytes_per_s": sum(d.size_bytes for d in received) / duration,
            "dropped": {reason: sum(d.dropped == reason for d in every) for reason in DROP_REASONS},
            "received_fraction": len(received) / len(every) if every else float("nan"),
        }
    }


def v2x_summary(records: list[dict]) -> dict:
    """``{"v2x": {...}}``: the episodes' payload and their mean bytes per second sent and
    received and mean received fraction; ``{}`` where no episode had cooperation."""
    parts = [r["v2x"] for r in records if "v2x" in r]
    if not parts:
        return {}
    return {
        "v2x": {
            "payload": parts[0]["payload"],
            "episodes": len(parts),
            # nanmean: an episode whose map has no junction for a unit offered no messages
            **{key: float(np.nanmean([p[key] for p in parts])) if any(np.isfinite(p[key]) for p in parts) else float("nan")
               for key in ("sent_bytes_per_s", "received_bytes_per_s", "received_fraction")},
        }
    }
