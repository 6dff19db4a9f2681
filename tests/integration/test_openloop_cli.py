"""map-sim export-spd and score-openloop end to end (subprocess)."""

import json
import subprocess
import sys

import pytest


def run(*args):
    return subprocess.run([sys.executable, "-m", "map_sim.cli", *args], capture_output=True, text=True, timeout=900)


@pytest.fixture(scope="module")
def spd(tmp_path_factory):
    root = tmp_path_factory.mktemp("spd") / "root"
    r = run("export-spd", "--scenario", "intersection-v1", "--episodes", "1", "--seed", "3", "--out", str(root))
    assert r.returncode == 0, r.stderr
    return root


def test_policy_then_its_predictions_file_score_the_same(spd, tmp_path):
    a = run("score-openloop", "--spd", str(spd), "--policy", "constant-velocity", "--out", str(tmp_path / "a"))
    assert a.returncode == 0, a.stderr
    s = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert s["frames"] > 10 and set(s["l2"]) == {"2.5s", "3.5s", "4.5s", "avg"} and len(s["per_step"]["l2"]) == 10
    assert s["metric_version"] == "1" and "challenge score" in a.stdout
    assert "reading root" in a.stdout and "planning targets" in a.stdout and "running constant-velocity" in a.stdout
    b = run("score-openloop", "--spd", str(spd), "--predictions", str(tmp_path / "a" / "predictions.json"), "--out", str(tmp_path / "b"))
    assert b.returncode == 0, b.stderr
    t = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert t["l2"] == pytest.approx(s["l2"], abs=1e-3) and t["score"] == pytest.approx(s["score"], abs=1e-3)


@pytest.mark.parametrize("policy", ["expert", "map"])
def test_expert_and_map_run_on_replays(spd, tmp_path, policy):
    r = run("score-openloop", "--spd", str(spd), "--policy", policy, "--ego-dt", "fixed", "--out", str(tmp_path / policy))
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / policy / "summary.json").read_text())
    assert s["ego_dt"] == "fixed" and s["plan_invalid"] == 0 and s["l2"]["avg"] < 10


def test_a_cooperative_run_names_its_payload_and_the_units_it_heard(spd, tmp_path):
    r = run("score-openloop", "--spd", str(spd), "--policy", "constant-velocity", "--v2x", "bev", "--out", str(tmp_path / "v"))
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "v" / "summary.json").read_text())
    assert s["source"]["v2x"] == "bev" and s["source"]["roadside_units"] == {"0000": ["0000-rsu0"]}


def test_the_exported_expert_future_scores_near_zero(spd, tmp_path):
    r = run("score-openloop", "--spd", str(spd), "--predictions", str(spd / "expert_predictions.json"), "--out", str(tmp_path / "e"))
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "e" / "summary.json").read_text())
    assert s["l2"]["avg"] < 0.1 and s["collision_rate"]["avg"] == 0 and s["offroad_rate"]["avg"] == 0


def test_a_checkpoint_replaces_the_shipped_weights(spd, tmp_path):
    from policies.map.policy import shipped_checkpoint

    ckpt = shipped_checkpoint()
    r = run("score-openloop", "--spd", str(spd), "--policy", "map", "--checkpoint", str(ckpt), "--out", str(tmp_path / "c"))
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "c" / "summary.json").read_text())
    from map_sim.policy import file_sha256

    assert s["source"] == {"policy": f"map@{ckpt.stem}-{file_sha256(ckpt)[:8]}", "checkpoint": str(ckpt)}


@pytest.mark.parametrize(
    "args, message",
    [
        ((), "give exactly one of --predictions FILE and --policy NAME"),
        (("--predictions", "p.json", "--checkpoint", "c.safetensors"), "--checkpoint needs --policy"),
        (("--policy", "expert", "--checkpoint", "c.safetensors"), "--checkpoint: policy 'expert' loads no checkpoint"),
        (("--policy", "mapp"), "--policy: unknown policy 'mapp'"),
        (("--policy", "expert", "--ego-dt", "nominal"), "--ego-dt must be actual or fixed"),
        (("--policy", "expert", "--sequences", "0099"), "sequence 0099 not present"),
        (("--policy", "expert", "--official-val"), "sequence 0003 not present"),
        (("--predictions", "p.json", "--v2x", "boxes"), "--v2x needs --policy"),
        (("--policy", "expert", "--v2x", "lidar"), "--v2x: 'lidar' is not one of"),
    ],
)
def test_bad_flags(spd, tmp_path, args, message):
    r = run("score-openloop", "--spd", str(spd), *args, "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and message in " ".join(r.stderr.split())
