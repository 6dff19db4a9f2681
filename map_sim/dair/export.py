"""Simulator episodes written as V2X-Seq-SPD replays (``map-sim export-spd``).

Each episode becomes one sequence of 10 Hz vehicle-side frames with calibs, LiDAR-frame
labels with track ids and classes (``Pedestrian``, or ``Car`` / ``Truck`` / ``Bus`` by
length: SUMO scenes have pedestrians), cooperative rows and labels, and one HD map per road map. Realism the
reader must cope with: world coordinates with a UTM-like offset, a LiDAR rotated 90° against
the NovAtel (so the heading must come from the composite pose), microsecond timestamps with
jitter, and the occasional dropped frame.

Where the scenario declares roadside units (``map_sim.v2x.units``), each unit gets an
infrastructure-side sequence over the same frames: its virtual-LiDAR-to-world calib (on the
ground below the unit, facing its junction) and labels of the agents it sees (its range and
occlusion; the ego is one of them), in its frame; every cooperative row pairs the vehicle
frame with the frame of the unit nearest the ego then, with a zero ``system_error_offset``.

``splits.json`` gives each sequence the split of the episode it came from (``dair.splits``),
``episodes.json`` that episode (scenario, seed) and how it ended (``termination``): a log
whose expert was hit or timed out is exported as it happened, and replayed it should end so.
Beside the replays, ``expert_predictions.json`` holds what the expert drove: for every
written frame, its logged positions 0.5 … 5 s later at exact simulator times, in that frame's
LiDAR frame (the predictions format of ``score-openloop``). Scored against the replays it
checks export, reading, 2 Hz resampling and scoring end to end: L2 is near zero, not zero,
only where a dropped frame moved a 2 Hz sample or its future by 0.1 s.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Callable

import numpy as np
import shapely

from map_sim.dair.format import point_text, yaw_of
from map_sim.dair.splits import write_splits
from map_sim.geometry import wrap_angle
from map_sim.scenarios import get_scenario
from map_sim.types import AGENT_PEDESTRIAN, EpisodeLog, RoadMap

WORLD_OFFSET = np.array([450000.0, 4400000.0])
LIDAR_HEIGHT = 1.6
BOX_HEIGHT = 1.6
TIMESTAMP_JITTER_S = 0.004
DROP_PROBABILITY = 0.02
# LiDAR -> NovAtel: the LiDAR's x axis is the NovAtel's y axis, 1.2 m above and 0.3 m ahead.
LIDAR_TO_NOVATEL = np.array([[0.0, -1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.3], [0.0, 0.0, 1.0, 1.2], [0, 0, 0, 1.0]])
EXPERT_PREDICTIONS = "expert_predictions.json"
EPISODES = "episodes.json"  # sequence id -> the simulator episode it came from and how that ended
BUS_LENGTH_M, TRUCK_LENGTH_M = 10.0, 6.5  # vehicle lengths from which DAIR-V2X would label Bus, Truck


def label_type(kind: int, length_m: float) -> str:
    """The DAIR-V2X label class of an agent of ``kind`` (``types.AGENT_*``) and length (m):
    ``Pedestrian``, or ``Bus`` / ``Truck`` / ``Car`` by the vehicle's length."""
    if kind == AGENT_PEDESTRIAN:
        return "Pedestrian"
    return "Bus" if length_m >= BUS_LENGTH_M else "Truck" if length_m >= TRUCK_LENGTH_M else "Car"


def pose(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0, x], [s, c, 0, y], [0, 0, 1, z], [0, 0, 0, 1.0]])


def _calib(t: np.ndarray) -> dict:
    return {"rotation": t[:3, :3].tolist(), "translation": [[float(v)] for v in t[:3, 3]]}


def _write(path: Path, data: object) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data))


def map_json(road_map: RoadMap) -> dict:
    """LANE / JUNCTION / CROSSWALK / STOPLINE in world coordinates (offset applied).

    Lane boundaries are the centreline offset by half the width along its normals; the parts
    of the drivable area no lane covers (joints between lanes) are JUNCTION polygons, so the
    union the scorer builds equals the simulator's drivable area.
    """
    lanes = {}
    predecessors: dict[str, list[str]] = {}
    for lane in road_map.lanes:
        for nxt in lane.successors:
            predecessors.setdefault(nxt, []).append(lane.id)
    for lane in road_map.lanes:
        c = lane.centreline
        d = np.gradient(c, axis=0)
        normal = np.stack([-d[:, 1], d[:, 0]], -1) / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
        left, right = c + normal * lane.width / 2, c - normal * lane.width / 2
        lanes[lane.id] = {
            "lane_type": "CITY_DRIVING",
            "turn_direction": "NONE",
            "is_intersection": False,
            "speed_limit": lane.speed_limit,
            "predecessors": predecessors.get(lane.id, []),
            "successors": list(lane.successors),
            "centerline": [point_text(*(p + WORLD_OFFSET)) for p in c],
            "left_boundary": [point_text(*(p + WORLD_OFFSET)) for p in left],
            "right_boundary": [point_text(*(p + WORLD_OFFSET)) for p in right],
        }
    covered = shapely.union_all([lane.polygon for lane in road_map.lanes])
    rest = road_map.drivable.difference(covered)
    junctions = {}
    for k, piece in enumerate(getattr(rest, "geoms", [rest])):
        if isinstance(piece, shapely.Polygon) and piece.area > 0.05:
            pts = np.asarray(piece.buffer(0.05).exterior.coords)[:-1]
            junctions[f"J{k}"] = {"polygon": [point_text(*(p + WORLD_OFFSET)) for p in pts]}
    return {"LANE": lanes, "JUNCTION": junctions, "CROSSWALK": {}, "STOPLINE": {}}


VEHICLE_CALIBS = ("lidar_to_camera", "lidar_to_novatel", "novatel_to_world")
INFRA_CALIBS = ("virtuallidar_to_camera", "virtuallidar_to_world")


def _frame_row(fid: str, seq: str, map_name: str, stamp: int, calibs: tuple[str, ...], lidar_label: str) -> dict:
    """One side's ``data_info.json`` row for frame ``fid`` of sequence ``seq``: its file paths
    (``calibs`` after the camera intrinsics, the LiDAR labels under ``label/<lidar_label>``)."""
    return {
        "image_path": f"image/{fid}.jpg",
        "pointcloud_path": f"velodyne/{fid}.pcd",
        "calib_camera_intrinsic_path": f"calib/camera_intrinsic/{fid}.json",
        **{f"calib_{name}_path": f"calib/{name}/{fid}.json" for name in calibs},
        "label_camera_std_path": f"label/camera/{fid}.json",
        "label_lidar_std_path": f"label/{lidar_label}/{fid}.json",
        "intersection_loc": map_name,
        "image_timestamp": str(stamp),
        "pointcloud_timestamp": str(stamp),
        "frame_id": fid,
        "sequence_id": seq,
    }


class SpdWriter:
    """Writes episodes into an SPD root, numbering frames and sequences consecutively."""

    def __init__(self, root: Path, seed: int = 0) -> None:
        self.root = Path(root)
        if (self.root / "cooperative" / "data_info.json").exists():
            raise FileExistsError(f"{self.root / 'cooperative/data_info.json'} exists: export into a new --out directory")
        self.vehicle_rows: list[dict] = []
        self.coop_rows: list[dict] = []
        self.next_frame = 0
        self.maps: set[str] = set()
        self.driven: dict[str, list] = {}  # frame id -> (10, 2) driven future, LiDAR frame
        self.splits: dict[str, str] = {}  # sequence id -> the split of the episode it came from
        self.episodes: dict[str, dict] = {}
        self.rng = np.random.default_rng([seed, 0x5D])
        self.infra_rows: list[dict] = []
        self.next_infra_frame = 0

    def add_episode(self, log: EpisodeLog) -> str:
        """Write one episode as the next sequence; returns its sequence id."""
        side = self.root / "vehicle-side"
        seq = f"{len(self.splits):04d}"
        self.splits[seq] = get_scenario(log.context.scenario_id).split_of(log.context.seed).name
        self.episodes[seq] = {"scenario": log.context.scenario_id, "seed": log.context.seed, "termination": log.termination}
        map_name = "sim_" + log.context.road_map.map_id.replace(":", "_")
        if map_name not in self.maps:
            _write(self.root / "maps" / f"{map_name}.json", map_json(log.context.road_map))
            self.maps.add(map_name)
        ids = np.arange(self.next_frame, self.next_frame + len(log.frames))
        self.next_frame += len(log.frames)
        keep = self.rng.random(len(ids)) >= DROP_PROBABILITY
        keep[0] = True
        jitter = np.clip(self.rng.normal(0.0, TIMESTAMP_JITTER_S, len(ids)), -0.02, 0.02)
        stamps = np.round((1.6e9 + log.times + jitter) * 1e6).astype(np.int64)
        kept = np.flatnonzero(keep)
        infra = self._infrastructure(log, seq, map_name, kept, stamps)  # per kept frame: (unit frame id, sequence)
        rows = []
        for k, frame in enumerate(log.frames):
            if not keep[k]:
                continue  # a dropped frame: its id is used up, nothing is written
            fid = f"{ids[k]:06d}"
            self.driven[fid] = log.ego_future[k].round(4).tolist()  # ego frame = LiDAR frame
            e = frame.world.ego
            xy = np.array([e.x, e.y]) + WORLD_OFFSET
            world_lidar = pose(xy[0], xy[1], LIDAR_HEIGHT, e.heading)
            _write(side / "calib" / "novatel_to_world" / f"{fid}.json", _calib(world_lidar @ np.linalg.inv(LIDAR_TO_NOVATEL)))
            _write(side / "calib" / "lidar_to_novatel" / f"{fid}.json", {"transform": _calib(LIDAR_TO_NOVATEL)})
            labels = self._labels(frame.world.agents, world_lidar)
            _write(side / "label" / "lidar" / f"{fid}.json", labels)
            inf_fid, _ = infra.get(k, ("", ""))
            _write(
                self.root / "cooperative" / "label" / f"{fid}.json",
                [{**b, "from_side": "veh", "veh_frame_id": fid, "inf_frame_id": inf_fid, "veh_track_id": b["track_id"]}
                 for b in labels],
            )
            rows.append(_frame_row(fid, seq, map_name, stamps[k], VEHICLE_CALIBS, "lidar"))
        for k, r in zip(kept, rows):
            r.update(start_frame_id=rows[0]["frame_id"], end_frame_id=rows[-1]["frame_id"], num_frames=len(rows))
            inf_fid, inf_seq = infra.get(k, ("", ""))
            self.coop_rows.append(
                {
                    "vehicle_frame": r["frame_id"],
                    "infrastructure_frame": inf_fid,
                    "vehicle_sequence": seq,
                    "infrastructure_sequence": inf_seq,
                    # simulated poses are exact: no calibration error between the two sides
                    "system_error_offset": {"delta_x": 0.0, "delta_y": 0.0} if inf_fid else "",
                }
            )
        self.vehicle_rows += rows
        return seq

    def _infrastructure(self, log: EpisodeLog, seq: str, map_name: str, kept: np.ndarray, stamps: np.ndarray
                        ) -> dict[int, tuple[str, str]]:
        """The scenario's roadside units' side of episode ``log``: for every kept frame, each
        unit's frame (its virtual-LiDAR-to-world calib and labels of the agents it sees, the
        ego among them, in its frame) in the unit's own sequence; returns, per kept frame
        index, the frame id and sequence of the unit nearest the ego then. Empty for a
        scenario that declares no units."""
        from map_sim.observe.builder import ObservationBuilder
        from map_sim.types import EgoState
        from map_sim.v2x.link import with_ego
        from map_sim.v2x.units import roadside_units

        if get_scenario(log.context.scenario_id).roadside is None:
            return {}
        units = roadside_units(log.context)
        if not units:
            return {}
        builder = ObservationBuilder()
        builder.reset(log.context)
        side = self.root / "infrastructure-side"
        ids = {}
        for u, unit in enumerate(units):
            unit_seq = f"{seq}-{unit.id}"
            start = self.next_infra_frame
            self.next_infra_frame += len(kept)
            xy = unit.xy + WORLD_OFFSET
            to_world = pose(xy[0], xy[1], 0.0, unit.heading)  # the virtual LiDAR: on the ground below the mount
            view = EgoState(unit.x, unit.y, unit.heading, 0.0)
            rows = []
            for n, k in enumerate(kept):
                fid = f"{start + n:06d}"
                ids.setdefault(k, {})[u] = fid
                agents = with_ego(log.frames[k].world)
                agents = dataclasses.replace(agents, valid=agents.valid & builder.seen_agents(view, agents, unit.range_m))
                _write(side / "calib" / "virtuallidar_to_world" / f"{fid}.json", _calib(to_world))
                _write(side / "label" / "virtuallidar" / f"{fid}.json", self._labels(agents, to_world))
                rows.append({**_frame_row(fid, unit_seq, map_name, stamps[k], INFRA_CALIBS, "virtuallidar"),
                             "lidar_id": unit.id})
            for r in rows:
                r.update(start_frame_id=rows[0]["frame_id"], end_frame_id=rows[-1]["frame_id"], num_frames=len(rows))
            self.infra_rows += rows
        out = {}
        for k, by_unit in ids.items():
            ego = log.frames[k].world.ego.xy
            u = min(by_unit, key=lambda u: float(np.hypot(*(units[u].xy - ego))))
            out[k] = (by_unit[u], f"{seq}-{units[u].id}")
        return out

    @staticmethod
    def _labels(agents, world_lidar: np.ndarray) -> list[dict]:
        inv = np.linalg.inv(world_lidar)
        out = []
        for k in np.flatnonzero(agents.valid):
            p = inv @ np.array([*(agents.xy[k] + WORLD_OFFSET), BOX_HEIGHT / 2, 1.0])
            yaw = float(wrap_angle(agents.heading[k] - yaw_of(world_lidar)))
            out.append(
                {
                    "token": f"{int(agents.ids[k]):06d}",
                    "type": label_type(int(agents.kind[k]), float(agents.length[k])),
                    "track_id": f"{int(agents.ids[k]):06d}",
                    "truncated_state": 0,
                    "occluded_state": 0,
                    "alpha": 0.0,
                    "2d_box": {"xmin": 0.0, "ymin": 0.0, "xmax": 0.0, "ymax": 0.0},
                    "3d_dimensions": {"h": BOX_HEIGHT, "w": float(agents.width[k]), "l": float(agents.length[k])},
                    "3d_location": {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])},
                    "rotation": yaw,
                }
            )
        return out

    def close(self) -> None:
        _write(self.root / "vehicle-side" / "data_info.json", self.vehicle_rows)
        _write(self.root / "cooperative" / "data_info.json", self.coop_rows)
        _write(self.root / "infrastructure-side" / "data_info.json", self.infra_rows)
        _write(self.root / EXPERT_PREDICTIONS, self.driven)
        write_splits(self.root, self.splits)
        _write(self.root / EPISODES, self.episodes)


def export_spd(
    scenario: str, episodes: int, seed: int, out: Path, on_episode: Callable[[int], None] | None = None,
    executor=None, retries: int = 0,
) -> dict:
    """Run the expert for ``episodes`` seeds on ``executor`` (default: in this process) and
    write them to ``out`` as SPD replays, in seed order. Seeds that still fail after
    ``retries`` are left out and listed in the result's ``failed``."""
    from map_sim.runs import EpisodeJob, PolicyRecipe, make_executor, run_jobs

    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    spec = get_scenario(scenario)
    writer = SpdWriter(out, seed)
    jobs = [EpisodeJob(spec.id, s, PolicyRecipe("expert"), keep_log=True) for s in range(seed, seed + episodes)]
    owned = executor is None
    executor = executor or make_executor("local")
    sequences, failed = [], []
    try:
        for outcome in run_jobs(jobs, executor, retries):
            if outcome.ok:
                sequences.append(writer.add_episode(outcome.log))
            else:
                failed.append({"seed": outcome.job.seed, "reason": outcome.failure})
            if on_episode:
                on_episode(outcome.job.seed)
    finally:
        writer.close()
        if owned:
            executor.close()
    return {"scenario": spec.id, "sequences": sequences, "frames": len(writer.vehicle_rows), "failed": failed}
