"""Reading a V2X-Seq-SPD root into 2 Hz planning samples.

Everything malformed raises SpdFormatError (``FILE: FIELD: problem``); with ``skip_bad`` the
frame (or sequence) concerned is left out and recorded in ``SpdReplays.skipped`` instead.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from map_sim.metrics.open_loop import VEHICLE_TYPES
from map_sim.dair.format import (
    SpdFormatError,
    load_json,
    number,
    parse_points,
    read_transform,
    resolve,
    yaw_of,
)

SAMPLE_BIN = 5  # 10 Hz frames -> 2 Hz samples: the first existing frame of each 5 ids
VEHICLE_TYPES_SET = frozenset(VEHICLE_TYPES)
DEFAULT_SPEED_LIMIT = 13.9  # m/s (50 km/h, urban) where a map lane gives none
MAX_SPEED_LIMIT = 70.0  # m/s: more is not a road's limit but a broken map
LABEL_RANGE_M = 1000.0  # |x|, |y| of a label in its LiDAR frame: beyond any sensor's reach
LABEL_SIZE_M = 50.0  # longest box side accepted (an articulated bus is ~25 m)


@dataclass(frozen=True)
class Box:
    """A labelled object in the LiDAR frame of its frame: centre (x, y) m, yaw rad, size m."""

    type: str
    track_id: str
    x: float
    y: float
    yaw: float
    length: float
    width: float


@dataclass(frozen=True)
class Frame:
    """One vehicle-side frame: id, sequence, timestamp (s), LiDAR pose in world (4 × 4), the
    cooperative labels in its LiDAR frame and its map name."""

    frame_id: str
    sequence: str
    timestamp: float
    world_lidar: np.ndarray
    boxes: tuple[Box, ...]
    map_name: str

    @property
    def yaw(self) -> float:
        return yaw_of(self.world_lidar)


@dataclass(frozen=True)
class HdMap:
    """Map polygons in world coordinates: lanes (left boundary + reversed right), junctions,
    crosswalks; lane boundaries as polylines."""

    name: str
    lane_ids: tuple[str, ...]
    centrelines: tuple[np.ndarray, ...]
    speed_limits: tuple[float, ...]
    successors: tuple[tuple[str, ...], ...]
    lane_polygons: tuple[np.ndarray, ...]
    junctions: tuple[np.ndarray, ...]
    crosswalks: tuple[np.ndarray, ...]
    boundaries: tuple[np.ndarray, ...]

    @property
    def drivable_polygons(self) -> tuple[np.ndarray, ...]:
        return self.lane_polygons + self.junctions + self.crosswalks


@dataclass(frozen=True)
class InfraUnit:
    """A roadside unit of the infrastructure side: its sequence id (one per unit in an
    exported root), and its virtual LiDAR's pose in world (4 × 4) at its first frame paired
    with the vehicle sequence (a unit does not move)."""

    sequence: str
    world_lidar: np.ndarray

    @property
    def yaw(self) -> float:
        return yaw_of(self.world_lidar)


@dataclass
class SpdReplays:
    """Per sequence, its 10 Hz frames (sorted by id), the indices of its 2 Hz samples and the
    roadside units its cooperative rows pair it with (none where the infrastructure side is
    empty or absent)."""

    root: Path
    frames: dict[str, list[Frame]]
    samples: dict[str, list[int]]
    maps: dict[str, HdMap]
    skipped: list[str] = field(default_factory=list)
    units: dict[str, tuple[InfraUnit, ...]] = field(default_factory=dict)


def _box(row: object, path: Path, k: int) -> Box:
    f = f"[{k}]"
    if not isinstance(row, dict):
        raise SpdFormatError(path, f, "expected a label object")
    try:
        dims, loc = row["3d_dimensions"], row["3d_location"]
        if not isinstance(dims, dict) or not isinstance(loc, dict):
            raise SpdFormatError(path, f"{f}.3d_dimensions/3d_location", "expected objects")
        r = LABEL_RANGE_M
        return Box(
            str(row["type"]),
            str(row.get("track_id", "")),
            number(loc["x"], path, f"{f}.3d_location.x", -r, r),
            number(loc["y"], path, f"{f}.3d_location.y", -r, r),
            number(row["rotation"], path, f"{f}.rotation", -100.0, 100.0),
            number(dims["l"], path, f"{f}.3d_dimensions.l", 0.0, LABEL_SIZE_M),
            number(dims["w"], path, f"{f}.3d_dimensions.w", 0.0, LABEL_SIZE_M),
        )
    except KeyError as exc:
        raise SpdFormatError(path, f"{f}.{exc.args[0]}", "missing") from None


def read_map(path: Path) -> HdMap:
    data = load_json(path)
    if not isinstance(data, dict):
        raise SpdFormatError(path, "(root)", "expected an object with LANE, JUNCTION, CROSSWALK")
    for key in ("LANE", "JUNCTION", "CROSSWALK"):
        if not isinstance(data.get(key, {}), dict):
            raise SpdFormatError(path, key, f"expected an object of id -> {key.lower()}")
    if not data.get("LANE"):
        raise SpdFormatError(path, "LANE", "no lanes: without them nothing is drivable and off-road cannot be scored")
    ids, centres, limits, succ, lanes, bounds = [], [], [], [], [], []
    for lane_id, lane in data["LANE"].items():
        if not isinstance(lane, dict):
            raise SpdFormatError(path, f"LANE.{lane_id}", "expected an object")
        left = parse_points(lane.get("left_boundary"), path, f"LANE.{lane_id}.left_boundary")
        right = parse_points(lane.get("right_boundary"), path, f"LANE.{lane_id}.right_boundary")
        ids.append(str(lane_id))
        centres.append(parse_points(lane.get("centerline"), path, f"LANE.{lane_id}.centerline"))
        limits.append(number(lane.get("speed_limit", DEFAULT_SPEED_LIMIT), path, f"LANE.{lane_id}.speed_limit", 0.0, MAX_SPEED_LIMIT))
        successors = lane.get("successors") or []
        if not isinstance(successors, list):
            raise SpdFormatError(path, f"LANE.{lane_id}.successors", "expected a list of lane ids")
        succ.append(tuple(str(x) for x in successors))
        lanes.append(np.concatenate([left, right[::-1]]))
        bounds += [left, right]
    polys = {}
    for key in ("JUNCTION", "CROSSWALK"):
        polys[key] = []
        for item_id, item in (data.get(key) or {}).items():
            if not isinstance(item, dict):
                raise SpdFormatError(path, f"{key}.{item_id}", "expected an object with a polygon")
            polys[key].append(parse_points(item.get("polygon"), path, f"{key}.{item_id}.polygon"))
        polys[key] = tuple(polys[key])
    return HdMap(
        path.stem, tuple(ids), tuple(centres), tuple(limits), tuple(succ), tuple(lanes), polys["JUNCTION"],
        polys["CROSSWALK"], tuple(bounds)
    )


def read_spd(
    root: Path, sequences: list[str] | None = None, skip_bad: bool = False, on_frame: Callable[[int, int], None] | None = None
) -> SpdReplays:
    """Read the vehicle-side and cooperative tables, poses, labels and maps under ``root``.
    ``on_frame(done, total)`` is called after each cooperative frame pair (a progress bar)."""
    root = Path(root)
    coop_path = root / "cooperative" / "data_info.json"
    veh_path = root / "vehicle-side" / "data_info.json"
    coop, veh = load_json(coop_path), load_json(veh_path)
    if not isinstance(coop, list):
        raise SpdFormatError(coop_path, "(root)", "expected a list of frame pairs")
    if not isinstance(veh, list):
        raise SpdFormatError(veh_path, "(root)", "expected a list of frames")
    by_id = {}
    for k, row in enumerate(veh):
        if not isinstance(row, dict) or "frame_id" not in row:
            raise SpdFormatError(veh_path, f"[{k}].frame_id", "missing")
        by_id[str(row["frame_id"])] = row
    wanted = set(sequences) if sequences else None
    skipped: list[str] = []
    frames: dict[str, list[Frame]] = {}
    paired: dict[str, dict[str, str]] = {}  # vehicle sequence -> infrastructure sequence -> its first frame id
    side = root / "vehicle-side"
    for k, pair in enumerate(coop):
        try:
            if not isinstance(pair, dict) or "vehicle_frame" not in pair:
                raise SpdFormatError(coop_path, f"[{k}].vehicle_frame", "missing")
            fid = str(pair["vehicle_frame"])
            seq = str(pair.get("vehicle_sequence", by_id.get(fid, {}).get("sequence_id", "")))
            if wanted is not None and seq not in wanted:
                continue
            if fid not in by_id:
                raise SpdFormatError(veh_path, f"frame_id {fid}", "listed in cooperative/data_info.json but absent")
            row = by_id[fid]
            try:
                stamp = int(row["pointcloud_timestamp"]) * 1e-6
            except (KeyError, TypeError, ValueError):
                raise SpdFormatError(veh_path, f"frame {fid}.pointcloud_timestamp", f"not an integer: {row.get('pointcloud_timestamp')!r}") from None
            t_nw = read_transform(resolve(side, row.get("calib_novatel_to_world_path"), veh_path, f"frame {fid}.calib_novatel_to_world_path"), nested=False)
            t_ln = read_transform(resolve(side, row.get("calib_lidar_to_novatel_path"), veh_path, f"frame {fid}.calib_lidar_to_novatel_path"), nested=True)
            # Cooperative (fused) labels are the planning ground truth; a frame without one
            # falls back to its vehicle-side LiDAR labels.
            label_path = resolve(root / "cooperative", f"label/{fid}.json", coop_path, f"[{k}].vehicle_frame")
            if not os.path.isfile(label_path) and row.get("label_lidar_std_path"):  # (False on a bad name, too)
                label_path = resolve(side, row["label_lidar_std_path"], veh_path, f"frame {fid}.label_lidar_std_path")
            labels = load_json(label_path)
            if not isinstance(labels, list):
                raise SpdFormatError(label_path, "(root)", "expected a list of labels")
            boxes = tuple(_box(b, label_path, j) for j, b in enumerate(labels))
            frames.setdefault(seq, []).append(
                Frame(fid, seq, stamp, t_nw @ t_ln, boxes, str(row.get("intersection_loc") or ""))
            )
            if pair.get("infrastructure_frame") and pair.get("infrastructure_sequence"):
                paired.setdefault(seq, {}).setdefault(str(pair["infrastructure_sequence"]), str(pair["infrastructure_frame"]))
        except SpdFormatError as exc:
            if not skip_bad:
                raise
            skipped.append(str(exc))
        if on_frame:
            on_frame(k + 1, len(coop))
    if wanted:
        for missing in sorted(wanted - set(frames)):
            msg = f"{coop_path}: vehicle_sequence: sequence {missing} not present"
            if not skip_bad:
                raise SpdFormatError(coop_path, "vehicle_sequence", f"sequence {missing} not present")
            skipped.append(msg)

    samples: dict[str, list[int]] = {}
    maps: dict[str, HdMap] = {}
    for seq in sorted(frames):
        seq_frames = sorted(frames[seq], key=lambda f: int(f.frame_id))
        try:
            stamps = np.array([f.timestamp for f in seq_frames])
            bad = np.flatnonzero(np.diff(stamps) <= 0)
            if len(bad):
                f = seq_frames[bad[0] + 1]
                raise SpdFormatError(veh_path, f"frame {f.frame_id}.pointcloud_timestamp", f"not after frame {seq_frames[bad[0]].frame_id}'s (sequence {seq})")
            for name in {f.map_name for f in seq_frames if f.map_name} - set(maps):
                maps[name] = read_map(resolve(root / "maps", f"{name}.json", veh_path, "intersection_loc"))
        except SpdFormatError as exc:
            if not skip_bad:
                raise
            skipped.append(f"{exc} (sequence {seq} skipped)")
            continue
        ids = np.array([int(f.frame_id) for f in seq_frames])
        bins = (ids - ids[0]) // SAMPLE_BIN
        first = np.flatnonzero(np.concatenate([[True], bins[1:] != bins[:-1]]))
        frames[seq] = seq_frames
        samples[seq] = first.tolist()
    frames = {s: f for s, f in frames.items() if s in samples}
    units = {}
    info_path = root / "infrastructure-side" / "data_info.json"
    with_units = [s for s in sorted(frames) if paired.get(s)]
    infra = None
    if with_units and info_path.is_file():  # a vehicle-only download has none
        try:
            infra = read_infra_frames(info_path)
        except SpdFormatError as exc:  # the vehicle side still replays, without any units
            if not skip_bad:
                raise
            skipped.append(f"{exc} (every sequence's roadside units left out)")
    for seq in with_units if infra is not None else ():
        try:
            units[seq] = read_units(info_path, infra, paired[seq])
        except SpdFormatError as exc:  # the vehicle side still replays, without its units
            if not skip_bad:
                raise
            skipped.append(f"{exc} (sequence {seq}'s roadside units left out)")
    return SpdReplays(root, frames, samples, maps, skipped, units)


def read_infra_frames(info_path: Path) -> dict[str, dict]:
    """``infrastructure-side/data_info.json``'s rows by frame id, read once for every sequence
    (the published table holds every unit frame of the dataset)."""
    rows = load_json(info_path)
    if not isinstance(rows, list):
        raise SpdFormatError(info_path, "(root)", "expected a list of frames")
    return {str(r.get("frame_id")): r for r in rows if isinstance(r, dict)}


def read_units(info_path: Path, by_id: dict[str, dict], pairs: dict[str, str]) -> tuple[InfraUnit, ...]:
    """The units of infrastructure sequences ``pairs`` (sequence -> its first paired frame id),
    from ``info_path``'s table ``by_id`` (``read_infra_frames``) and each frame's
    virtual-LiDAR-to-world calib, which lies beside it."""
    side = info_path.parent
    units = []
    for seq, fid in sorted(pairs.items()):
        if fid not in by_id:
            raise SpdFormatError(info_path, f"frame_id {fid}", "listed in cooperative/data_info.json but absent")
        calib = resolve(side, by_id[fid].get("calib_virtuallidar_to_world_path"), info_path,
                        f"frame {fid}.calib_virtuallidar_to_world_path")
        units.append(InfraUnit(seq, read_transform(calib, nested=False)))
    return tuple(units)


def read_split(path: Path) -> list[str]:
    """Sequence ids from a split file: a JSON list, or an object with a "val" (or
    "sequences") list, as UniV2X's cooperative-split-data-spd.json."""
    data = load_json(Path(path))
    if isinstance(data, dict):
        data = data.get("val", data.get("sequences"))
    if not isinstance(data, list) or not all(isinstance(s, (str, int)) and not isinstance(s, bool) for s in data):
        raise SpdFormatError(path, "val", "expected a list of sequence ids")
    if not data:
        raise SpdFormatError(path, "val", "lists no sequences (an empty split would score nothing, not everything)")
    return [f"{int(s):04d}" if str(s).isdigit() else str(s) for s in data]


def transform_points(t: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Apply a 4 × 4 transform to planar points (..., 2) (z = 0)."""
    return xy @ t[:2, :2].T + t[:2, 3]

