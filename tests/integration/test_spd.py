"""export-spd -> reader -> targets -> scorer, and every bad-input case of the reader."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from map_sim.dair.export import DROP_PROBABILITY, EXPERT_PREDICTIONS, WORLD_OFFSET, export_spd, label_type
from map_sim.dair.format import SpdFormatError
from map_sim.dair.reader import read_spd, read_split
from map_sim.dair.score import align_predictions, load_predictions
from map_sim.dair.targets import planning_targets
from map_sim.geometry import to_local
from map_sim.metrics.open_loop import score_open_loop
from map_sim.policy import make_policy
from map_sim.rollout import run_episode
from map_sim.scenarios import get_scenario
from map_sim.types import AGENT_PEDESTRIAN, AGENT_VEHICLE


@pytest.fixture(scope="module")
def spd(tmp_path_factory):
    root = tmp_path_factory.mktemp("spd") / "root"
    export_spd("intersection-v1", 1, 1, root)
    return root


@pytest.fixture(scope="module")
def scored(spd):
    replays = read_spd(spd)
    infos, targets = planning_targets(replays)
    return replays, infos, targets


def test_reading_and_targets_report_their_progress(spd):
    frames, samples = [], []
    replays = read_spd(spd, on_frame=lambda done, total: frames.append((done, total)))
    pairs = len(json.loads((spd / "cooperative/data_info.json").read_text()))
    assert frames == [(k, pairs) for k in range(1, pairs + 1)]
    infos, _ = planning_targets(replays, on_sample=lambda done, total: samples.append((done, total)))
    assert samples == [(k, len(infos)) for k in range(1, len(infos) + 1)]


def test_layout(spd):
    for rel in ("vehicle-side/data_info.json", "cooperative/data_info.json", "infrastructure-side/data_info.json"):
        assert (spd / rel).exists()
    assert json.loads((spd / "episodes.json").read_text()) == {"0000": {"scenario": "intersection-v1", "seed": 1, "termination": "route_end"}}
    rows = json.loads((spd / "vehicle-side/data_info.json").read_text())
    assert all(len(r["frame_id"]) == 6 and r["sequence_id"] == "0000" for r in rows)
    stamps = [int(r["pointcloud_timestamp"]) for r in rows]
    assert np.all(np.diff(stamps) > 0) and np.std(np.diff(stamps)) > 1000  # µs, with jitter
    hd = json.loads(next((spd / "maps").glob("*.json")).read_text())
    assert set(hd) == {"LANE", "JUNCTION", "CROSSWALK", "STOPLINE"}
    assert next(iter(hd["LANE"].values()))["centerline"][0].startswith("(45")


@pytest.mark.parametrize("kind, length, label", [
    (AGENT_PEDESTRIAN, 0.5, "Pedestrian"), (AGENT_PEDESTRIAN, 12.0, "Pedestrian"),
    (AGENT_VEHICLE, 4.5, "Car"), (AGENT_VEHICLE, 6.5, "Truck"), (AGENT_VEHICLE, 12.0, "Bus"),
])
def test_agents_are_labelled_with_the_dair_class_of_their_kind_and_length(kind, length, label):
    assert label_type(kind, length) == label


def test_round_trip_ground_truth_equals_the_simulated_future(scored):
    """Waypoints read back equal the logged ego positions 0.5 s … 5 s ahead, in the ego frame."""
    replays, infos, targets = scored
    log = run_episode(get_scenario("intersection-v1"), make_policy("expert"), 1)
    frames = replays.frames["0000"]
    ids = [int(f.frame_id) for f in frames]
    step_of = {fid: k for k, fid in enumerate(ids)}  # frame id = log step (ids start at 0)
    checked = 0
    for n, i in enumerate(replays.samples["0000"][:-10]):
        k = ids[i]
        fut_ids = [ids[j] for j in replays.samples["0000"][n + 1 : n + 11]]
        want = to_local(log.ego[fut_ids, :2], log.ego[k, :2], log.ego[k, 2])
        assert targets.gt[n] == pytest.approx(want, abs=1e-3)
        checked += 1
    assert checked > 5 and len(step_of) == len(frames)


def test_two_hz_sampling_keeps_the_first_frame_of_each_bin(scored):
    replays, _, _ = scored
    ids = np.array([int(f.frame_id) for f in replays.frames["0000"]])
    picked = ids[replays.samples["0000"]]
    assert len(set(picked // 5)) == len(picked) and all(p == ids[ids // 5 == p // 5].min() for p in picked)
    # The exporter drops ~2 % of frames, so some bins start late.
    assert len(ids) < ids[-1] + 1 or DROP_PROBABILITY == 0


def test_heading_comes_from_the_composite_lidar_pose(scored):
    replays, infos, _ = scored
    log = run_episode(get_scenario("intersection-v1"), make_policy("expert"), 1)
    f = replays.frames["0000"][0]
    assert f.yaw == pytest.approx(log.ego[0, 2], abs=1e-6)  # not the NovAtel's, rotated by 90°
    assert f.world_lidar[:2, 3] == pytest.approx(log.ego[0, :2] + WORLD_OFFSET, abs=1e-6)


def test_gt_scores_perfectly_and_ego_dt_variants_differ(spd, scored):
    replays, infos, targets = scored
    res = score_open_loop(targets.gt, targets)
    assert res["l2"]["avg"] == 0.0 and res["collision_rate"]["avg"] == 0.0 and res["offroad_rate"]["avg"] == 0.0
    _, fixed = planning_targets(replays, "fixed")
    fixed_infos, _ = planning_targets(replays, "fixed")
    speeds = np.array([i.can_bus.speed for i in infos])
    speeds_fixed = np.array([i.can_bus.speed for i in fixed_infos])
    assert not np.allclose(speeds, speeds_fixed) and np.allclose(speeds, speeds_fixed, rtol=0.2, atol=0.5)


def test_drivable_is_the_union_of_lanes_and_junctions(scored):
    _, _, targets = scored
    assert targets.drivable[:, 100, 100].all()  # the ego stands on the road at every sample
    assert 0.05 < targets.drivable.mean() < 0.6


def test_split_and_sequence_selection(spd, tmp_path):
    (tmp_path / "split.json").write_text(json.dumps({"val": ["0000"]}))
    assert read_split(tmp_path / "split.json") == ["0000"]
    with pytest.raises(SpdFormatError, match="sequence 0042 not present"):
        read_spd(spd, ["0042"])


def _copy(spd, tmp_path):
    root = tmp_path / "bad"
    shutil.copytree(spd, root)
    return root


def _first_row(root):
    return json.loads((root / "vehicle-side/data_info.json").read_text())


def _write_rows(root, rows):
    (root / "vehicle-side/data_info.json").write_text(json.dumps(rows))


@pytest.mark.parametrize(
    "breakage, message",
    [
        ("missing_calib", "novatel_to_world/000000.json: (file): missing"),
        ("bad_json", "cooperative/data_info.json: (file): bad JSON"),
        ("bad_shape", "lidar_to_novatel/000000.json: transform.rotation: shape (2, 3), expected (3, 3)"),
        ("bad_point", "LANE."),
        ("time_backwards", "pointcloud_timestamp: not after frame"),
        ("escape", "calib_novatel_to_world_path: path '../../etc/passwd' leaves the dataset root"),
        ("long_name", "(file): cannot read (File name too long)"),  # found by test_fuzz's SPD trees
    ],
)
def test_bad_input_names_file_and_field(spd, tmp_path, breakage, message):
    root = _copy(spd, tmp_path)
    rows = _first_row(root)
    if breakage == "missing_calib":
        (root / "vehicle-side/calib/novatel_to_world/000000.json").unlink()
    elif breakage == "bad_json":
        (root / "cooperative/data_info.json").write_text("[{")
    elif breakage == "bad_shape":
        (root / "vehicle-side/calib/lidar_to_novatel/000000.json").write_text(
            json.dumps({"transform": {"rotation": [[1, 0, 0], [0, 1, 0]], "translation": [[0], [0], [0]]}})
        )
    elif breakage == "bad_point":
        path = next((root / "maps").glob("*.json"))
        hd = json.loads(path.read_text())
        lane = next(iter(hd["LANE"].values()))
        lane["left_boundary"][0] = "__import__('os')"
        path.write_text(json.dumps(hd))
    elif breakage == "time_backwards":
        rows[3]["pointcloud_timestamp"] = rows[1]["pointcloud_timestamp"]
        _write_rows(root, rows)
    elif breakage == "escape":
        rows[0]["calib_novatel_to_world_path"] = "../../etc/passwd"
        _write_rows(root, rows)
    elif breakage == "long_name":
        rows[0]["intersection_loc"] = "x" * 300  # names the map file maps/xxx….json
        _write_rows(root, rows)
    with pytest.raises(SpdFormatError) as info:
        read_spd(root)
    assert message in str(info.value) and "\n" not in str(info.value)


def test_skip_bad_scores_the_rest_and_says_why(spd, tmp_path):
    root = _copy(spd, tmp_path)
    (root / "vehicle-side/calib/novatel_to_world/000003.json").unlink()
    replays = read_spd(root, skip_bad=True)
    assert len(replays.skipped) == 1 and "000003.json: (file): missing" in replays.skipped[0]
    assert "000003" not in [f.frame_id for f in replays.frames["0000"]]


def test_vehicle_side_labels_stand_in_for_a_missing_cooperative_label(spd, tmp_path):
    root = _copy(spd, tmp_path)
    (root / "cooperative/label/000004.json").unlink()
    (root / "vehicle-side/label/lidar/000004.json").write_text(json.dumps([]))  # vehicle side saw nothing
    frame = next(f for f in read_spd(root).frames["0000"] if f.frame_id == "000004")
    assert frame.boxes == ()
    (root / "vehicle-side/label/lidar/000004.json").unlink()
    with pytest.raises(SpdFormatError, match="label/lidar/000004.json: \\(file\\): missing"):
        read_spd(root)


def test_prediction_files(scored, tmp_path):
    _, infos, targets = scored
    tokens = [i.token for i in infos]
    np.savez(tmp_path / "p.npz", **{t: targets.gt[k] for k, t in enumerate(tokens)})
    assert np.allclose(load_predictions(tmp_path / "p.npz")[tokens[0]], targets.gt[0])
    (tmp_path / "p.json").write_text(json.dumps({t: {"planning_traj": [targets.gt[k].tolist()]} for k, t in enumerate(tokens)}))
    assert np.allclose(load_predictions(tmp_path / "p.json")[tokens[1]], targets.gt[1])
    (tmp_path / "p.pkl").write_bytes(b"")
    with pytest.raises(SpdFormatError, match="--allow-pickle"):
        load_predictions(tmp_path / "p.pkl")
    (tmp_path / "bad.json").write_text(json.dumps({tokens[0]: [[0, 0]] * 3}))
    with pytest.raises(SpdFormatError, match=f"bad.json: {tokens[0]}: prediction shape"):
        load_predictions(tmp_path / "bad.json")


def test_expert_driven_future_scores_near_zero_and_exactly_zero_where_no_frame_dropped(spd, scored):
    """The exporter's expert_predictions.json: zero error (to its 1e-4 m rounding) on samples
    whose 2 Hz frames all sit on whole 0.5 s steps; only a dropped frame moves a sample."""
    replays, infos, targets = scored
    pred = align_predictions(load_predictions(spd / EXPERT_PREDICTIONS), infos, spd / EXPERT_PREDICTIONS)
    ids = np.array([int(f.frame_id) for f in replays.frames["0000"]])[replays.samples["0000"]]
    err = np.linalg.norm(pred - targets.gt, axis=-1) * targets.mask  # (N, 10)
    exact = 0
    for n in range(len(ids)):
        window = ids[n : n + 11]
        if len(window) == 11 and np.all(window == ids[n] + 5 * np.arange(11)):
            assert err[n].max() < 1e-3
            exact += 1
    assert exact > 3
    res = score_open_loop(pred, targets)
    assert res["l2"]["avg"] < 0.1
    assert res["collision_rate"]["avg"] == 0 and res["offroad_rate"]["avg"] == 0


def test_the_infrastructure_side_is_the_roadside_unit_seeing_the_scene(spd):
    """intersection-v1 declares one unit: its sequence has a frame for every vehicle frame, each
    cooperative row points at it, and the ego (track -2) it labels stands where the vehicle side
    says the ego was."""
    from map_sim.dair.format import load_json

    vehicle = {r["frame_id"]: r for r in load_json(spd / "vehicle-side/data_info.json")}
    infra = {r["frame_id"]: r for r in load_json(spd / "infrastructure-side/data_info.json")}
    coop = load_json(spd / "cooperative/data_info.json")
    assert len(infra) == len(vehicle) and {r["sequence_id"] for r in infra.values()} == {"0000-rsu0"}
    assert all(p["infrastructure_frame"] in infra and p["infrastructure_sequence"] == "0000-rsu0"
               and p["system_error_offset"] == {"delta_x": 0.0, "delta_y": 0.0} for p in coop)
    checked = 0
    for pair in coop:
        row = infra[pair["infrastructure_frame"]]
        calib = load_json(spd / "infrastructure-side" / row["calib_virtuallidar_to_world_path"])
        to_world = np.eye(4)
        to_world[:3, :3], to_world[:3, 3] = calib["rotation"], np.ravel(calib["translation"])
        labels = load_json(spd / "infrastructure-side" / row["label_lidar_std_path"])
        ego = [b for b in labels if b["track_id"] == "-00002"]
        if not ego:
            continue  # the ego outside the unit's range or hidden
        loc = ego[0]["3d_location"]
        world = to_world @ np.array([loc["x"], loc["y"], loc["z"], 1.0])
        veh = load_json(spd / "vehicle-side" / vehicle[pair["vehicle_frame"]]["calib_novatel_to_world_path"])
        novatel_xy = np.ravel(veh["translation"])[:2]
        assert np.hypot(*(world[:2] - novatel_xy)) < 1.0  # the ego box centre vs its NovAtel (0.3 m apart)
        assert all(np.hypot(b["3d_location"]["x"], b["3d_location"]["y"]) <= 60.0 + 4.0 for b in labels)
        checked += 1
    assert checked > 10


def test_the_replayed_units_stand_where_the_episode_placed_them(spd):
    """The reader gives each sequence the units its cooperative rows pair it with, at their
    calibrated poses; replayed, the context carries them with the spec's height and range: the
    poses of the units the episode itself had (less the exporter's world offset)."""
    from map_sim.backends.replay import PinnedReplay
    from map_sim.rollout import ClosedLoop
    from map_sim.v2x.units import roadside_units

    replays = read_spd(spd)
    (seq,) = replays.samples
    assert [u.sequence for u in replays.units[seq]] == ["0000-rsu0"]
    spec = get_scenario("intersection-v1")
    loop = ClosedLoop(spec)
    loop.reset(1)
    (placed,) = roadside_units(loop.context)
    loop.close()
    replay = ClosedLoop(get_scenario("spd-replay"), backend=PinnedReplay(replays, seq))
    replay.reset(0)
    (unit,) = roadside_units(replay.context)
    replay.close()
    assert unit.id == "0000-rsu0" and (unit.height_m, unit.range_m) == (spec.roadside.height_m, spec.roadside.range_m)
    assert np.allclose(unit.xy - WORLD_OFFSET, placed.xy, atol=1e-6)
    # the closed-loop replay (bench --scenario spd-replay) carries the same unit
    from map_sim.backends.replay import ReplayBackend

    replay_spec = get_scenario("spd-replay").with_options({"spd_root": str(spd)})
    seed = next(s.first_seed for s in replay_spec.splits if s.name == json.loads((spd / "splits.json").read_text())[seq])
    context, _ = ReplayBackend().reset(replay_spec, seed, 10)
    assert context.roadside == (unit,)
    assert unit.heading == pytest.approx(placed.heading, abs=1e-9)
    assert np.allclose(np.array(unit.junction) - WORLD_OFFSET, placed.junction, atol=1.0)


def test_a_root_without_its_infrastructure_side_reads_without_units(spd, tmp_path):
    """A vehicle-only copy of a root (its cooperative rows still name the unit's frames) reads
    as before, with no units; one whose unit calib is missing names the file."""
    bare = tmp_path / "bare"
    shutil.copytree(spd, bare, ignore=shutil.ignore_patterns("infrastructure-side"))
    replays = read_spd(bare)
    assert replays.units == {} and replays.samples == read_spd(spd).samples
    broken = tmp_path / "broken"
    shutil.copytree(spd, broken)
    shutil.rmtree(broken / "infrastructure-side" / "calib" / "virtuallidar_to_world")
    with pytest.raises(SpdFormatError, match="virtuallidar_to_world"):
        read_spd(broken)
    assert read_spd(broken, skip_bad=True).units == {}
    (broken / "infrastructure-side" / "data_info.json").write_text("{}")
    with pytest.raises(SpdFormatError, match=r"infrastructure-side.data_info.json: \(root\): expected a list of frames"):
        read_spd(broken)
    lenient = read_spd(broken, skip_bad=True)
    assert lenient.units == {} and lenient.samples == read_spd(spd).samples
    assert [m for m in lenient.skipped if "units left out" in m] == [
        f"{broken / 'infrastructure-side' / 'data_info.json'}: (root): expected a list of frames (every sequence's roadside units left out)"]


def test_the_infrastructure_table_is_read_once_for_every_sequence(spd, tmp_path, monkeypatch):
    """The published infrastructure table holds every unit frame of the dataset: reading it
    once per sequence would cost the whole file each time. The root's one sequence is split in
    two here, both paired with the same unit."""
    import map_sim.dair.reader as reader

    root = tmp_path / "two"
    shutil.copytree(spd, root)
    veh, coop = (root / "vehicle-side/data_info.json", root / "cooperative/data_info.json")
    rows, pairs = json.loads(veh.read_text()), json.loads(coop.read_text())
    second = {r["frame_id"] for r in rows[len(rows) // 2:]}
    for r in rows:
        r["sequence_id"] = "0001" if r["frame_id"] in second else r["sequence_id"]
    for p in pairs:
        p["vehicle_sequence"] = "0001" if p["vehicle_frame"] in second else p["vehicle_sequence"]
    veh.write_text(json.dumps(rows)), coop.write_text(json.dumps(pairs))
    reads = []
    real = reader.load_json
    monkeypatch.setattr(reader, "load_json", lambda path: reads.append(Path(path).relative_to(root).as_posix()) or real(path))
    replays = read_spd(root)
    (a,), (b,) = replays.units["0000"], replays.units["0001"]
    assert sorted(replays.units) == ["0000", "0001"] and a.sequence == b.sequence and np.array_equal(a.world_lidar, b.world_lidar)
    assert reads.count("infrastructure-side/data_info.json") == 1


def test_open_loop_with_v2x_hands_the_policy_the_recorded_units_messages(spd, scored, monkeypatch):
    """score-openloop's policy path with --v2x boxes: the observation of every sample carries
    the unit's boxes, and the ego the unit sees is among them, where the log has it; without
    --v2x nothing arrives. A policy that ignores the link plans the same either way."""
    from map_sim.dair.score import policy_predictions
    from map_sim.v2x.link import V2XConfig

    replays, infos, _ = scored
    seen = []

    class Spy:
        name, needs_privileged = "spy", False

        def reset(self, seed):
            pass

        def act(self, obs):
            seen.append(obs)
            return make_policy("constant-velocity").act(obs)

    monkeypatch.setattr("map_sim.dair.score.make_policy", lambda name, checkpoint=None: Spy())
    with_link, _ = policy_predictions(replays, infos, "spy", v2x=V2XConfig("boxes"))
    received = [len(o.v2x) for o in seen]
    egos = [o.v2x[0] for o in seen]
    seen.clear()
    without, _ = policy_predictions(replays, infos, "spy")
    assert received and min(received) == 1 and not any(o.v2x for o in seen)
    assert np.array_equal(with_link, without)
    # the unit sees the replayed ego itself (id -2) where the ego is: at the origin of its own
    # frame, heading 0 (ground-truth perception, an ideal link: this frame's message)
    assert all(m.age_s == 0.0 for m in egos)
    assert sum(-2 in m.ids for m in egos) > len(egos) // 2
    for m in egos:
        if -2 in m.ids:
            assert np.allclose(m.boxes[list(m.ids).index(-2), :3], 0.0, atol=1e-5)  # float32 on the wire
