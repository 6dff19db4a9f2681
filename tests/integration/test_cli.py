"""Subprocess smoke tests of the map-sim command line."""

import json
import subprocess
import sys

import pytest


def run(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "map_sim.cli", *args], capture_output=True, text=True, cwd=cwd, timeout=600
    )


def test_bench_writes_summary_and_episode_lines(tmp_path):
    out = tmp_path / "run"
    r = run("bench", "--scenario", "intersection-v1", "--split", "dev", "--policy", "constant-velocity", "--episodes", "2",
            "--seed", "4", "--out", str(out), "--no-calibrate")
    assert r.returncode == 0, r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scenario"] == "intersection-v1" and summary["policy"] == "constant-velocity"
    assert (summary["episodes"], summary["seed"], summary["metric_version"]) == (2, 4, "1")
    assert summary["config"]["sim_hz"] == 10 and "highway-env" in summary["versions"]
    for name in ("collision_rate", "at_fault_collision_rate", "offroad_rate", "route_completion",
                 "success_rate", "score", "min_ttc", "plan_latency_ms"):
        m = summary["metrics"][name]
        assert set(m) >= {"mean", "ci95"} and m["ci95"][0] <= m["mean"] <= m["ci95"][1]
    lines = [json.loads(x) for x in (out / "episodes.jsonl").read_text().splitlines()]
    assert [x["seed"] for x in lines] == [4, 5]
    assert [x["route_command"] for x in lines] == ["forward", "left"]  # the routes of seeds 4 and 5
    groups = summary["by_command"]
    assert {c: g["episodes"] for c, g in groups.items()} == {"forward": 1, "left": 1}
    for command, group in groups.items():
        (line,) = [x for x in lines if x["route_command"] == command]
        assert group["terminations"] == {line["termination"]: 1}
        assert group["metrics"]["route_completion"]["mean"] == line["metrics"]["route_completion"]
    assert "collision_rate" in r.stdout and "by route command" in r.stdout  # the result tables


def test_bench_resumes_instead_of_rerunning(tmp_path):
    out = tmp_path / "run"
    args = ("bench", "--policy", "constant-velocity", "--episodes", "1", "--out", str(out), "--no-calibrate")
    assert run(*args).returncode == 0
    first = (out / "episodes.jsonl").read_text()
    assert run(*args[:4], "2", *args[5:]).returncode == 0
    lines = (out / "episodes.jsonl").read_text().splitlines()
    assert lines[0] == first.strip() and len(lines) == 2


def test_bench_runs_calibration_baselines(tmp_path):
    out = tmp_path / "run"
    r = run("bench", "--policy", "constant-velocity", "--episodes", "1", "--out", str(out), "--time-limit", "2")
    assert r.returncode == 0, r.stderr
    assert json.loads((out / "calibration" / "expert" / "summary.json").read_text())["policy"] == "expert"


@pytest.mark.parametrize(
    "args, message",
    [
        (("--scenario", "crossroads"), "--scenario: unknown scenario 'crossroads'; valid: highway-v1, intersection-v1"),
        (("--policy", "mapp"), "--policy: unknown policy 'mapp'; valid: ad-mlp, constant-velocity, expert"),
        (("--on-collision", "bounce"), "--on-collision must be one of"),
        (("--plan-hz", "3"), "must be a whole multiple of --plan-hz"),
        (("--episodes", "0"), "Invalid value for '--episodes'"),
    ],
)
def test_bad_flags_give_one_line_errors(args, message, tmp_path):
    r = run("bench", *args, "--out", str(tmp_path / "x"))
    assert r.returncode == 2
    assert message in " ".join(r.stderr.split())
    assert not (tmp_path / "x" / "summary.json").exists()


def test_bench_with_a_checkpoint_names_the_run_after_it(tmp_path):
    from policies.map.policy import shipped_checkpoint

    ckpt = shipped_checkpoint()
    out = tmp_path / "run"
    r = run("bench", "--policy", "map", "--checkpoint", str(ckpt), "--episodes", "1", "--time-limit", "1",
            "--out", str(out), "--no-calibrate")
    assert r.returncode == 0, r.stderr
    summary = json.loads((out / "summary.json").read_text())
    from map_sim.policy import file_sha256

    sha = file_sha256(ckpt)
    assert summary["policy"] == f"map@{ckpt.stem}-{sha[:8]}" and summary["checkpoint"] == str(ckpt)
    assert summary["checkpoint_sha256"] == sha


@pytest.mark.parametrize(
    "command, args, message",
    [
        ("bench", ("--policy", "constant-velocity", "--checkpoint", "x.safetensors"),
         "--checkpoint: policy 'constant-velocity' loads no checkpoint"),
        ("bench", ("--policy", "map", "--checkpoint", "missing.safetensors"), "--checkpoint: missing.safetensors: no such checkpoint"),
        # the network's input is checked before any episode runs, shipped weights too
        ("bench", ("--policy", "map", "--bev-signals"), "--policy: map reads 5 BEV channels, the observation has 6 "
         "(agents@-0.0s, agents@-0.5s, agents@-1.0s, road_surface, lane_markings, signals); drop --bev-signals"),
        ("collect", ("--driver", "mapp"), "--driver: unknown policy 'mapp'"),
        ("collect", ("--driver", "map", "--labeller", "oracle"), "--labeller: unknown labeller 'oracle'; valid: expert, expert-commit"),
        ("collect", ("--driver", "map", "--driver-checkpoint", "missing.safetensors"),
         "--driver-checkpoint: missing.safetensors: no such checkpoint"),
    ],
)
def test_bad_checkpoint_flags_give_one_line_errors(command, args, message, tmp_path):
    r = run(command, *args, "--out", str(tmp_path / "x"), cwd=tmp_path)
    assert r.returncode == 2 and message in " ".join(r.stderr.split())
    assert not (tmp_path / "x").exists()


def test_foreign_results_directory_is_refused(tmp_path):
    out = tmp_path / "run"
    assert run("bench", "--policy", "constant-velocity", "--episodes", "1", "--out", str(out), "--no-calibrate").returncode == 0
    r = run("bench", "--policy", "expert", "--episodes", "1", "--out", str(out), "--no-calibrate")
    assert r.returncode == 2 and "choose another --out" in r.stderr


def test_listing_commands():
    scen = run("scenarios")
    assert scen.returncode == 0 and all(s in scen.stdout for s in ("intersection-v1", "roundabout-v1", "merge-v1", "highway-v1"))
    pol = run("policies")
    assert pol.returncode == 0 and "expert" in pol.stdout and "constant-velocity" in pol.stdout
