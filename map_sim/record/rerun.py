"""Rerun recordings of closed-loop episodes and open-loop replays; the only module importing rerun.

``RerunSink`` is a per-step sink (``map_sim.sinks``): it keeps the observations and plans of
the episode and, when it ends, writes one ``.rrd`` from the EpisodeLog. With recording off
nothing runs.
Timeline: ``sim_time`` (a duration, s). Oriented boxes are closed line strips, since
``Boxes2D`` cannot rotate in rerun 0.41.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rerun as rr
import shapely

from map_sim import events
from map_sim.geometry import to_parent
from map_sim.observe.signals import stop_bar_corners
from map_sim.sinks import EpisodeSink
from map_sim.types import EpisodeLog, Observation, Plan, RoadMap

TIMELINE = "sim_time"
MASK_NAMES = ("drivable", "divider", "crosswalk", "boundary")
EGO_COLOUR, AGENT_COLOUR, PLAN_COLOUR, GT_COLOUR = (230, 60, 60), (60, 120, 230), (40, 200, 90), (240, 200, 40)
LIGHT_COLOURS = {"r": (230, 30, 30), "R": (230, 30, 30), "y": (250, 180, 0), "Y": (250, 180, 0), "u": (250, 120, 0),
                 "g": (40, 200, 60), "G": (40, 200, 60)}  # SUMO's letters; any other is grey


@dataclass
class PlannerTrace:
    """What a policy saw and the plan the tracker followed at each call, kept only when recording."""

    observations: list[Observation] = field(default_factory=list)
    plans: list[Plan] = field(default_factory=list)


class RerunSink(EpisodeSink):
    """Records the episode into ``directory/SCENARIO-POLICY-seedN.rrd``; ``result()`` is the path.

    Ground truth map masks are drawn beside the policy's own when available, so the sink asks
    for privileged observations (the policy still sees only what it asked for)."""

    needs_privileged = True

    def __init__(self, directory: Path, config: dict | None = None) -> None:
        self.directory, self.config = Path(directory), config or {}
        self.trace, self.path = PlannerTrace(), None

    def on_reset(self, context, world) -> None:
        self.trace, self.path = PlannerTrace(), None

    def on_observation(self, observation: Observation) -> None:
        self.trace.observations.append(observation)

    def on_plan(self, call) -> None:
        self.trace.plans.append(call.plan)

    def on_end(self, log: EpisodeLog) -> None:
        from map_sim.metrics.aggregate import score_episode

        ctx = log.context
        path = self.directory / f"{ctx.scenario_id}-{log.policy}-seed{ctx.seed}.rrd"
        self.path = str(record_episode(path, log, self.trace, score_episode(log), self.config))

    def result(self) -> str | None:
        return self.path


def _strips(geom) -> list[np.ndarray]:
    """Outline polylines of a shapely geometry."""
    out = []
    for g in getattr(geom, "geoms", [geom]):
        if g.is_empty:
            continue
        if isinstance(g, shapely.Polygon):
            out.append(np.asarray(g.exterior.coords))
            out += [np.asarray(r.coords) for r in g.interiors]
        elif isinstance(g, (shapely.LineString, shapely.LinearRing)):
            out.append(np.asarray(g.coords))
    return out


def _closed(corners: np.ndarray) -> np.ndarray:
    """(N, 5, 2): each box's corners with the first repeated, a closed line strip."""
    return np.concatenate([corners, corners[:, :1]], axis=1)


def log_map(rec: rr.RecordingStream, road_map: RoadMap) -> None:
    rec.log("world/map/lanes", rr.LineStrips2D([np.asarray(l.polygon.exterior.coords) for l in road_map.lanes], colors=(90, 90, 90)), static=True)
    rec.log("world/map/boundary", rr.LineStrips2D(_strips(road_map.boundary), colors=(200, 200, 200)), static=True)
    rec.log("world/map/dividers", rr.LineStrips2D(_strips(road_map.dividers), colors=(150, 150, 60)), static=True)
    rec.log("world/map/crosswalks", rr.LineStrips2D([s for c in road_map.crosswalks for s in _strips(c)]), static=True)


def record_episode(
    path: Path, log: EpisodeLog, trace: PlannerTrace | None = None, metrics: dict | None = None, config: dict | None = None
) -> Path:
    """Write one closed-loop episode to ``path`` (.rrd) and return it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ctx = log.context
    rec = rr.RecordingStream("map-sim", recording_id=f"{ctx.scenario_id}-{log.policy}-{ctx.seed}")
    rec.save(str(path))
    meta = {"scenario": ctx.scenario_id, "seed": ctx.seed, "policy": log.policy, "termination": log.termination,
            "config": config or {}, "metrics": metrics or {}}
    rec.log("episode", rr.TextDocument(json.dumps(meta, indent=2), media_type="text/markdown"), static=True)
    log_map(rec, ctx.road_map)
    rec.log("world/route", rr.LineStrips2D([ctx.route.centreline], colors=(120, 60, 160)), static=True)

    from map_sim.metrics.facts import EpisodeFacts

    facts = EpisodeFacts(log)
    overlap = facts.overlap.any(1)
    offroad = events.is_offroad(facts.corner_offroad_m)
    kin = facts.kinematics
    agents = log.agents
    corners = agents.corners()
    ego = log.ego
    call_index = 0
    bars: dict[tuple[str, ...], np.ndarray] = {}  # signal lanes -> their stop bars (N, 5, 2)
    for t, frame in enumerate(log.frames):
        rec.set_time(TIMELINE, duration=float(log.times[t]))
        valid = agents.valid[t]
        rec.log("world/agents", rr.LineStrips2D(_closed(corners[t][valid]), colors=AGENT_COLOUR,
                                                labels=[str(i) for i in agents.ids[t][valid]]))
        rec.log("world/ego/box", rr.LineStrips2D(_closed(log.ego_corners[t : t + 1]), colors=EGO_COLOUR))
        rec.log("world/ego/position", rr.Points2D(ego[t : t + 1, :2], colors=EGO_COLOUR))
        rec.log("world/ego/path", rr.LineStrips2D([ego[: t + 1, :2]], colors=EGO_COLOUR))
        if frame.world.signals:
            lanes, lights = zip(*frame.world.signals)
            if lanes not in bars:  # the same lanes every step: their bars are drawn once
                bars[lanes] = _closed(stop_bar_corners(ctx.road_map, lanes))
            rec.log("world/signals", rr.LineStrips2D(bars[lanes],
                                                     colors=[LIGHT_COLOURS.get(c, (128, 128, 128)) for c in lights],
                                                     labels=list(lights)))
        rec.log("status/speed", rr.Scalars(float(ego[t, 3])))
        rec.log("metrics/ttc_s", rr.Scalars(float(facts.ttc_s[t])))
        if len(kin["accel_lon"]):
            for name in ("accel_lon", "accel_lat", "yaw_rate"):
                rec.log(f"status/{name}", rr.Scalars(float(kin[name][t])))
        if overlap[t] and (t == 0 or not overlap[t - 1]):
            rec.log("events", rr.TextLog("collision", level="ERROR"))
        if offroad[t] and (t == 0 or not offroad[t - 1]):
            rec.log("events", rr.TextLog("off-road", level="WARN"))
        if events.entered_red(frame.world):
            rec.log("events", rr.TextLog("red light", level="WARN"))
        if frame.plan_call is not None:
            plan = frame.plan_call.plan
            start = frame.plan_call.ego or (log.frames[t - 1].world.ego if t > 0 else frame.world.ego)
            world_plan = to_parent(np.concatenate([np.zeros((1, 2)), plan.waypoints]), start.xy, start.heading)
            rec.log("world/plan", rr.LineStrips2D([world_plan], colors=PLAN_COLOUR))
            rec.log("planner/latency_ms", rr.Scalars(frame.plan_call.latency_ms))
            if frame.plan_call.invalid:
                rec.log("events", rr.TextLog(f"plan rejected: {frame.plan_call.reason}", level="WARN"))
            if "alpha" in plan.info and np.isfinite(plan.info["alpha"]):
                rec.log("planner/alpha", rr.Scalars(float(plan.info["alpha"])))
            if trace is not None and call_index < len(trace.observations):
                _log_observation(rec, trace.observations[call_index], trace.plans[call_index])
            call_index += 1
    rec.flush()
    rec.disconnect()
    return path


def _log_observation(rec: rr.RecordingStream, obs: Observation, plan: Plan) -> None:
    for name, layer in zip(obs.channels, obs.bev):
        rec.log(f"bev/{name}", rr.Image(layer))
    if obs.privileged is not None:
        for name, layer in zip(MASK_NAMES, obs.privileged.map_masks):
            rec.log(f"map/gt/{name}", rr.Image((layer * 255).astype(np.uint8)))
    masks = plan.info.get("map_masks")
    if masks is not None:
        for name, layer in zip(MASK_NAMES, np.asarray(masks)):
            rec.log(f"map/predicted/{name}", rr.Image((np.clip(layer, 0, 1) * 255).astype(np.uint8)))


def record_replay(path: Path, context, worlds, samples: list[int], predictions: np.ndarray, ground_truth: np.ndarray,
                  mask: np.ndarray, meta: dict) -> Path:
    """Write one SPD replay sequence: map, agents, ego path, and at each 2 Hz sample the
    predicted and ground-truth futures (ego frame -> world)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream("map-sim", recording_id=f"{context.scenario_id}-replay")
    rec.save(str(path))
    rec.log("episode", rr.TextDocument(json.dumps(meta, indent=2), media_type="text/markdown"), static=True)
    log_map(rec, context.road_map)
    sample_of = {i: n for n, i in enumerate(samples)}
    path_xy = np.array([(w.ego.x, w.ego.y) for w in worlds])
    for t, w in enumerate(worlds):
        rec.set_time(TIMELINE, duration=float(w.time))
        valid = w.agents.valid
        rec.log("world/agents", rr.LineStrips2D(_closed(w.agents.corners()[valid]), colors=AGENT_COLOUR,
                                                labels=[str(i) for i in w.agents.ids[valid]]))
        e = w.ego
        rec.log("world/ego/box", rr.LineStrips2D(_closed(e.corners()[None]), colors=EGO_COLOUR))
        rec.log("world/ego/position", rr.Points2D([[e.x, e.y]], colors=EGO_COLOUR))
        rec.log("world/ego/path", rr.LineStrips2D([path_xy[: t + 1]], colors=EGO_COLOUR))
        if t in sample_of:
            n = sample_of[t]
            rec.log("world/plan", rr.LineStrips2D([to_parent(predictions[n], e.xy, e.heading)], colors=PLAN_COLOUR))
            valid_gt = mask[n] > 0
            rec.log("world/ground_truth", rr.LineStrips2D([to_parent(ground_truth[n][valid_gt], e.xy, e.heading)], colors=GT_COLOUR))
            err = np.linalg.norm(predictions[n] - ground_truth[n], axis=1)[valid_gt]
            rec.log("planner/l2_m", rr.Scalars(float(err.mean()) if len(err) else 0.0))
    rec.flush()
    rec.disconnect()
    return path


def summarize(path: Path) -> dict:
    """What an .rrd holds: entity paths, rows per entity, frames and time range on sim_time."""
    import rerun.chunk as rc

    store = rc.RrdReader(str(path)).store()
    entities: dict[str, int] = {}
    times: set[float] = set()
    for chunk in store.stream().to_chunks():
        rows = chunk.num_rows
        entities[chunk.entity_path] = entities.get(chunk.entity_path, 0) + rows
        if TIMELINE in chunk.timeline_names:
            batch = chunk.to_record_batch()
            times.update(t.total_seconds() for t in batch.column(batch.schema.names.index(TIMELINE)).to_pylist())
    ordered = sorted(times)
    return {
        "path": str(path),
        "entities": dict(sorted(entities.items())),
        "frames": len(ordered),
        "time_range_s": [ordered[0], ordered[-1]] if ordered else [],
    }


def read_column(path: Path, entity: str, component: str) -> tuple[list[float], list]:
    """(sim_time values, component values) of one entity: for tests and studies."""
    import rerun.chunk as rc

    times, values = [], []
    for chunk in rc.RrdReader(str(path)).store().stream().to_chunks():
        if chunk.entity_path != entity:
            continue
        batch = chunk.to_record_batch()
        names = batch.schema.names
        col = next(n for n in names if n.endswith(component))
        values += batch.column(names.index(col)).to_pylist()
        if TIMELINE in names:
            times += [t.total_seconds() for t in batch.column(names.index(TIMELINE)).to_pylist()]
    order = np.argsort(times, kind="stable") if times else []
    return [times[i] for i in order], [values[i] for i in order]
