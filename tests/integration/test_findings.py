"""Each finding of issue 12 (tried as a new user would), as a test: wrong numbers and lost data
first, then tracebacks that are now one-line errors."""

import json
import pickle
import shutil

import gymnasium as gym
import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from map_sim.metrics.registry import METRICS
from policies.map.checkpoint import FORMAT, load_checkpoint
from policies.map.config import get_config
from policies.map.policy import shipped_checkpoint
from tests.cli_runner import assert_one_line_error, invoke

EXPERT_1 = ("bench", "--policy", "expert", "--no-calibrate", "--episodes", "1")


# --- resume never mixes configs ----------------------------------------------------------------

@pytest.mark.parametrize(
    "first, second, field",
    [
        (("--time-limit", "0.5"), (), "config.time_limit_s 0.5 here, None now"),
        (("--sim-hz", "4", "--time-limit", "0.5"), ("--sim-hz", "4", "--time-limit", "0.5", "--on-collision", "continue"),
         "config.on_collision 'end' here, 'continue' now"),
    ],
)
def test_resume_refuses_another_config(tmp_path, first, second, field):
    out = tmp_path / "d"
    assert invoke(*EXPERT_1, *first, "--out", out).exit_code == 0
    before = (out / "episodes.jsonl").read_text()
    r = invoke(*EXPERT_1[:-1], "2", *second, "--out", out)
    assert_one_line_error(r, "--out: ", field, "choose another --out")
    assert (out / "episodes.jsonl").read_text() == before  # nothing lost, nothing added


def test_two_checkpoints_of_one_name_are_two_runs(tmp_path):
    from map_sim.policy import policy_label

    a, b = tmp_path / "a" / "x.safetensors", tmp_path / "b" / "x.safetensors"
    for path in (a, b):
        path.parent.mkdir()
        shutil.copy(shipped_checkpoint(), path)
    b.write_bytes(b.read_bytes() + b" ")  # same weights, other bytes: another file
    assert policy_label("map", a) != policy_label("map", b)  # and so are their default --out directories
    assert policy_label("map", a).split("-")[-1] == policy_label("map", shipped_checkpoint()).split("-")[-1]


def test_train_never_overwrites_a_checkpoint_silently(tmp_path):
    ckpt = tmp_path / "map.safetensors"
    ckpt.write_bytes(b"trained weights")
    r = invoke("train", "--data", tmp_path / "nodata", "--out", ckpt)
    assert_one_line_error(r, "--out: ", "exists: pass --resume to continue its training or --overwrite to replace it")
    assert ckpt.read_bytes() == b"trained weights"


@pytest.mark.parametrize(
    "flag, value, message",
    [
        ("--time-limit", "inf", "--time-limit must be a finite number > 0, got inf"),
        ("--time-limit", "nan", "Invalid value for '--time-limit'"),  # NaN fails typer's own range check
        ("--plan-hz", "inf", "--plan-hz must be a finite number > 0, got inf"),
    ],
)
def test_non_finite_rates_and_limits_are_refused(tmp_path, flag, value, message):
    r = invoke(*EXPERT_1, flag, value, "--out", tmp_path / "x")
    assert_one_line_error(r, message)
    assert not (tmp_path / "x" / "summary.json").exists()


def test_score_openloop_never_overwrites_a_result_and_leaves_no_stale_predictions(small_spd, tmp_path):
    out = tmp_path / "ol"
    assert invoke("score-openloop", "--spd", small_spd, "--policy", "constant-velocity", "--out", out).exit_code == 0
    first = (out / "summary.json").read_text()
    r = invoke("score-openloop", "--spd", small_spd, "--predictions", small_spd / "expert_predictions.json", "--out", out)
    assert_one_line_error(r, "--out: ", "summary.json exists; choose another --out or pass --overwrite")
    assert (out / "summary.json").read_text() == first
    r = invoke("score-openloop", "--spd", small_spd, "--predictions", small_spd / "expert_predictions.json",
               "--out", out, "--overwrite")
    assert r.exit_code == 0, r.stderr
    assert not (out / "predictions.json").exists()  # the policy run's predictions went with its summary
    assert json.loads((out / "summary.json").read_text())["source"]["predictions"].endswith("expert_predictions.json")


# --- SPD input that scored wrongly -------------------------------------------------------------

def _copy(spd, tmp_path):
    root = tmp_path / "spd"
    shutil.copytree(spd, root)
    return root


def _score(root, *extra, predictions=None):
    return invoke("score-openloop", "--spd", root, "--predictions", predictions or root / "expert_predictions.json",
                  "--out", root.parent / "out", *extra)


def test_an_empty_map_file_is_an_error_not_zero_offroad(small_spd, tmp_path):
    root = _copy(small_spd, tmp_path)
    map_file = next((root / "maps").glob("*.json"))
    map_file.write_text("{}")
    assert_one_line_error(_score(root), str(map_file), "LANE: no lanes")


def test_a_scaled_rotation_is_refused(small_spd, tmp_path):
    root = _copy(small_spd, tmp_path)
    calib = sorted((root / "vehicle-side/calib/novatel_to_world").glob("*.json"))[3]
    data = json.loads(calib.read_text())
    data["rotation"] = (np.array(data["rotation"]) * 5).tolist()
    calib.write_text(json.dumps(data))
    assert_one_line_error(_score(root), str(calib), "rotation: not a rotation")


def test_an_empty_split_scores_nothing_not_everything(small_spd, tmp_path):
    split = tmp_path / "split.json"
    split.write_text("[]")
    assert_one_line_error(_score(small_spd, "--split", split), str(split), "lists no sequences")


def test_absurd_predictions_are_refused_not_scored_as_nan(small_spd, tmp_path):
    preds = json.loads((small_spd / "expert_predictions.json").read_text())
    token = next(iter(preds))
    preds[token] = [[1e308, 1e308]] * 10
    path = tmp_path / "p.json"
    path.write_text(json.dumps(preds))
    assert_one_line_error(_score(small_spd, predictions=path), str(path), token, "prediction beyond ±200 m")


def test_non_finite_metrics_in_records_never_reach_the_summary(tmp_path):
    out = tmp_path / "d"
    assert invoke(*EXPERT_1, "--time-limit", "0.5", "--out", out).exit_code == 0
    rec = json.loads((out / "episodes.jsonl").read_text())
    rec["metrics"]["success"] = 7
    (out / "episodes.jsonl").write_text(json.dumps(rec) + "\n")
    r = invoke(*EXPERT_1, "--time-limit", "0.5", "--out", out)
    assert_one_line_error(r, "episodes.jsonl:1: ", "'metrics.success' = 7 is a rate outside [0, 1]")


def _crafted(tmp_path, tensors=None, **meta):
    """The shipped checkpoint's weights under edited metadata (and tensors)."""
    weights = tensors if tensors is not None else load_file(str(shipped_checkpoint()))
    path = tmp_path / "crafted.safetensors"
    save_file(weights, str(path), metadata={"format": FORMAT, "info": "{}", **meta})
    return path


CONFIG = json.dumps(get_config("small").to_dict())


def test_nan_weights_are_refused(tmp_path):
    weights = load_file(str(shipped_checkpoint()))
    name = next(iter(weights))
    weights[name] = torch.full_like(weights[name], float("nan"))
    path = _crafted(tmp_path, weights, config=CONFIG)
    r = invoke(*EXPERT_1, "--policy", "map", "--checkpoint", path, "--out", tmp_path / "x")
    assert_one_line_error(r, "--checkpoint: ", str(path), f"tensor {name!r}: contains NaN or inf")


@pytest.mark.parametrize(
    "meta, message",
    [
        ({}, "metadata field 'config': missing"),
        ({"config": "[1, 2]"}, "metadata field config: expected an object, got list"),
        ({"config": json.dumps({**get_config("small").to_dict(), "colour": "red"})}, "config.colour: unknown field"),
        ({"config": json.dumps({**get_config("small").to_dict(), "dim": "64"})}, "config.dim: expected an integer >= 1, got '64'"),
        ({"config": json.dumps(get_config("paper").to_dict())}, "weights do not match the config"),
        ({"config": "{not json"}, "metadata field 'config': not JSON"),
        ({"config": json.dumps({**get_config("small").to_dict(), "loss": {"ade": "x"}})},
         "config.loss.ade: expected a finite number >= 0, got 'x'"),
    ],
)
def test_crafted_checkpoints_give_one_line_errors(tmp_path, meta, message):
    path = _crafted(tmp_path, **meta)
    r = invoke(*EXPERT_1, "--policy", "map", "--checkpoint", path, "--out", tmp_path / "x")
    assert_one_line_error(r, "--checkpoint: ", str(path), message)


def test_a_tensor_of_the_wrong_shape_names_it(tmp_path):
    weights = load_file(str(shipped_checkpoint()))
    name = next(k for k, v in weights.items() if v.ndim == 2)
    weights[name] = weights[name][:, :-1].contiguous()
    path = _crafted(tmp_path, weights, config=CONFIG)
    with pytest.raises(ValueError, match=rf"tensor '{name}': shape .* the config needs"):
        load_checkpoint(path)


# --- paths checked before any work -------------------------------------------------------------

@pytest.mark.parametrize("command", ["bench", "score-openloop", "export-spd"])
def test_out_or_record_pointing_at_a_file(small_spd, tmp_path, command):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    args = {"bench": EXPERT_1, "export-spd": ("export-spd", "--episodes", "1"),
            "score-openloop": ("score-openloop", "--spd", small_spd, "--policy", "constant-velocity")}[command]
    assert_one_line_error(invoke(*args, "--out", blocker), "--out: ", "is a file, not a directory")
    assert_one_line_error(invoke(*args, "--out", blocker / "sub"), "--out: cannot write to")
    if command != "export-spd":
        r = invoke(*args, "--out", tmp_path / "fine", "--record", blocker)
        assert_one_line_error(r, "--record: ", "is a file, not a directory")
        assert not (tmp_path / "fine" / "summary.json").exists()


# --- SPD trees that gave tracebacks ------------------------------------------------------------

def _edit_first(root, pattern, edit):
    path = sorted(root.glob(pattern))[0]
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))
    return path


def _label(value_path, value):
    def edit(labels):
        target = labels[0]
        *parents, last = value_path
        for key in parents:
            target = target[key]
        target[last] = value
    return edit


def _first_lane(edit):
    def apply(data):
        edit(data["LANE"][next(iter(data["LANE"]))])
    return apply


@pytest.mark.parametrize(
    "pattern, edit, message",
    [
        ("cooperative/label/*.json", _label(["3d_location", "x"], float("nan")), "3d_location.x: nan is outside"),
        ("cooperative/label/*.json", _label(["3d_dimensions", "l"], 1e7), "3d_dimensions.l: 10000000.0 is outside [0, 50]"),
        ("cooperative/label/*.json", _label(["3d_dimensions", "w"], "wide"), "3d_dimensions.w: not a number: 'wide'"),
        ("maps/*.json", _first_lane(lambda lane: lane.update(speed_limit="fast")), "speed_limit: not a number: 'fast'"),
        ("maps/*.json", lambda data: data.update(LANE=[1, 2]), "LANE: expected an object of id -> lane"),
        ("maps/*.json", lambda data: data["JUNCTION"].update(J0="here"), "JUNCTION.J0: expected an object with a polygon"),
    ],
)
@pytest.mark.parametrize("skip_bad", [False, True])
def test_malformed_spd_fields_give_one_line_errors(small_spd, tmp_path, pattern, edit, message, skip_bad):
    root = _copy(small_spd, tmp_path)
    path = _edit_first(root, pattern, edit)
    if not skip_bad:
        assert_one_line_error(_score(root), str(path), message)
        return
    r = _score(root, "--skip-bad")
    # With --skip-bad the frame (labels) or sequence (map) is left out and listed; a map error
    # leaves no sample at all, which is itself a one-line error.
    assert "Traceback" not in r.stderr
    if r.exit_code == 0:
        assert message in " ".join(r.stderr.split()) and "skipped:" in r.stderr
    else:
        assert_one_line_error(r, "no samples to score")


# --- predictions files that gave tracebacks ----------------------------------------------------

def test_a_pickle_renamed_json_or_npz_is_an_error_that_executes_nothing(small_spd, tmp_path):
    for suffix in (".json", ".npz"):
        path = tmp_path / f"preds{suffix}"
        path.write_bytes(pickle.dumps({"000000": [[0.0, 0.0]] * 10}))
        assert_one_line_error(_score(small_spd, predictions=path), str(path))


def test_an_object_array_npz_is_refused(small_spd, tmp_path):
    path = tmp_path / "preds.npz"
    np.savez(path, **{"000000": np.array([object()] * 20, dtype=object)})
    assert_one_line_error(_score(small_spd, predictions=path), str(path), "not a numeric .npz archive")


# --- the Gymnasium env --------------------------------------------------------------------------

def test_gym_actions_outside_the_action_space_are_invalid_plans():
    import map_sim.envs  # noqa: F401  (registers)

    env = gym.make("map_sim/Intersection-v1")
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.full((10, 2), 500.0, np.float32))
    assert info["plan_invalid"] and info["plan_problem"] == "waypoints beyond ±200 m"
    _, _, _, _, info = env.step(np.zeros((10, 2), np.float32))
    assert not info["plan_invalid"]
    env.close()


def test_step_before_reset_says_so():
    from map_sim.envs import MapSimEnv

    env = MapSimEnv("intersection-v1")
    with pytest.raises(gym.error.ResetNeeded, match="call reset"):
        env.step(np.zeros((10, 2), np.float32))
    env.close()


def test_every_metric_is_validated_in_records():
    # A new metric is validated by the record check without being listed anywhere else.
    from map_sim.results import EpisodeFileError, check_record

    base = {"scenario": "s", "policy": "p", "seed": 0, "termination": "route_end", "metrics": {n: 0.0 for n in METRICS}}
    for name in METRICS:
        bad = {**base, "metrics": {**base["metrics"], name: float("inf")}}
        with pytest.raises(EpisodeFileError, match=f"metrics.{name}"):
            check_record(bad, "f:1")
