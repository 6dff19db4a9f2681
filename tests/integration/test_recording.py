"""Rerun recordings read back with rerun's own API: entities, frame counts and values."""

import subprocess
import sys

import numpy as np
import pytest

from map_sim.metrics.facts import EpisodeFacts
from map_sim.policy import make_policy
from map_sim.record.rerun import RerunSink, read_column, record_episode, summarize
from map_sim.rollout import RunConfig, run_episode
from map_sim.scenarios import get_scenario


@pytest.fixture(scope="module")
def expert_recording(tmp_path_factory):
    sink = RerunSink(tmp_path_factory.mktemp("rec"))
    log = run_episode(get_scenario("intersection-v1"), make_policy("expert"), 1, RunConfig(time_limit_s=4.0), sinks=(sink,))
    return sink.result(), log


def test_entities_and_frame_count(expert_recording):
    path, log = expert_recording
    info = summarize(path)
    assert info["frames"] == len(log.frames) and info["time_range_s"] == pytest.approx([0.0, log.times[-1]])
    for entity in ("/world/ego/position", "/world/ego/box", "/world/ego/path", "/world/agents", "/world/plan",
                   "/world/map/lanes", "/world/route", "/status/speed", "/planner/latency_ms", "/episode",
                   "/map/gt/drivable", "/bev/road_surface", "/metrics/ttc_s"):
        assert entity in info["entities"], entity
    assert info["entities"]["/world/plan"] == len(log.plan_calls)


def test_logged_ego_position_equals_the_episode_log(expert_recording):
    path, log = expert_recording
    times, values = read_column(path, "/world/ego/position", "positions")
    assert np.allclose(times, log.times)
    assert np.allclose(np.array([v[0] for v in values]), log.ego[:, :2], atol=1e-4)
    _, speeds = read_column(path, "/status/speed", "scalars")
    assert np.allclose(np.ravel(speeds), log.ego[:, 3], atol=1e-5)
    _, ttc = read_column(path, "/metrics/ttc_s", "scalars")
    assert np.ravel(ttc).min() == pytest.approx(EpisodeFacts(log).min_ttc_s)


def test_collision_is_an_event_at_its_step(tmp_path):
    log = run_episode(get_scenario("intersection-v1"), make_policy("constant-velocity"), 4)
    first = int(np.flatnonzero(EpisodeFacts(log).overlap.any(1))[0])
    path = record_episode(tmp_path / "cv.rrd", log)
    times, texts = read_column(path, "/events", "text")
    texts = [t[0] for t in texts]  # one text per logged row
    assert "collision" in texts and times[texts.index("collision")] == pytest.approx(log.times[first])


def test_map_recording_has_alpha_and_predicted_masks(tmp_path):
    sink = RerunSink(tmp_path)
    log = run_episode(get_scenario("intersection-v1"), make_policy("map"), 0, RunConfig(time_limit_s=1.5), sinks=(sink,))
    info = summarize(sink.result())
    assert "/planner/alpha" in info["entities"] and "/map/predicted/drivable" in info["entities"]
    _, alpha = read_column(sink.result(), "/planner/alpha", "scalars")
    assert np.allclose(np.ravel(alpha), [c.plan.info["alpha"] for c in log.plan_calls], atol=1e-6)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "map_sim.cli", *args], capture_output=True, text=True, timeout=600)


def test_bench_and_openloop_record_and_play_summary(tmp_path):
    r = _cli("bench", "--policy", "constant-velocity", "--episodes", "1", "--no-calibrate", "--time-limit", "2",
             "--out", str(tmp_path / "b"), "--record", str(tmp_path / "rec"))
    assert r.returncode == 0, r.stderr
    rrd = tmp_path / "rec" / "intersection-v2-constant-velocity-seed200000.rrd"  # the default: test split
    assert rrd.exists() and "recording:" in r.stdout
    s = _cli("play", "--summary", str(rrd))
    assert s.returncode == 0 and "/world/ego/position" in s.stdout and "21 frames" in s.stdout
    e = _cli("export-spd", "--episodes", "1", "--out", str(tmp_path / "spd"))
    assert e.returncode == 0, e.stderr
    o = _cli("score-openloop", "--spd", str(tmp_path / "spd"), "--policy", "constant-velocity",
             "--out", str(tmp_path / "ol"), "--record", str(tmp_path / "olrec"))
    assert o.returncode == 0, o.stderr
    info = summarize(tmp_path / "olrec" / "spd-0000.rrd")
    assert "/world/ground_truth" in info["entities"] and "/world/plan" in info["entities"]
    _, gt_rows = read_column(tmp_path / "olrec" / "spd-0000.rrd", "/world/ground_truth", "strips")
    assert len(gt_rows) == info["entities"]["/world/plan"] > 0


def test_play_without_a_display_says_how(tmp_path, expert_recording, monkeypatch):
    path, _ = expert_recording
    env = {k: v for k, v in __import__("os").environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    r = subprocess.run([sys.executable, "-m", "map_sim.cli", "play", str(path)], capture_output=True, text=True, env=env)
    assert r.returncode == 2 and "rerun " in r.stderr and "--summary" in r.stderr


def test_recording_off_never_imports_rerun(tmp_path):
    code = (
        "import sys; from pathlib import Path; from map_sim.bench import BenchRun, run_bench; "
        "from map_sim.runs import PolicyRecipe, make_executor; "
        f"run_bench('intersection-v1', [BenchRun(PolicyRecipe('constant-velocity'), Path({str(tmp_path / 'x')!r}))], 1, 0, "
        "make_executor('local'), split='dev'); "
        "assert 'rerun' not in sys.modules, 'rerun imported'"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
