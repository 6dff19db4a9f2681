"""Same numbers whichever executor ran them, and nothing lost or doubled when a run is killed."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from map_sim.bench import BenchRun, run_bench
from map_sim.results import comparable_summary
from map_sim.rollout import RunConfig
from map_sim.runs import EpisodeJob, PolicyRecipe, make_executor, run_jobs

SHORT = RunConfig(time_limit_s=4.0)


def _bench(tmp_path, kind, workers, policies=("map", "expert"), episodes=4, ray_address=None):
    executor = make_executor(kind, workers, ray_address=ray_address)
    try:
        runs = [BenchRun(PolicyRecipe(p), tmp_path / kind / p) for p in policies]
        return run_bench("intersection-v1", runs, episodes, 3, executor, SHORT, split="dev")
    finally:
        executor.close()


def test_local_process_and_ray_give_the_same_summary(tmp_path):
    local = _bench(tmp_path, "local", 1)
    process = _bench(tmp_path, "process", 2)
    ray = _bench(tmp_path, "ray", 2)
    for name in ("map", "expert"):
        assert local[name]["completed"] == 4 and local[name]["executor"]["kind"] == "local"
        assert process[name]["executor"] == {"kind": "process", "workers": 2, "threads": 1}
        assert comparable_summary(local[name]) == comparable_summary(process[name]) == comparable_summary(ray[name])
    # The episode lines too, timings aside, in seed order.
    def lines(kind):
        rows = [json.loads(x) for x in (tmp_path / kind / "map" / "episodes.jsonl").read_text().splitlines()]
        for r in rows:
            r["metrics"] = {k: v for k, v in r["metrics"].items() if not k.startswith("plan_latency") and k != "plan_over_budget"}
        return rows

    assert [r["seed"] for r in lines("process")] == [3, 4, 5, 6]
    assert lines("local") == lines("process") == lines("ray")


def test_an_episode_is_bit_identical_in_another_process():
    jobs = [EpisodeJob("intersection-v1", s, PolicyRecipe("map"), SHORT, keep_log=True) for s in (1, 2)]
    logs = {}
    for kind, workers in (("local", 1), ("process", 2)):
        executor = make_executor(kind, workers)
        try:
            logs[kind] = [o.log for o in run_jobs(jobs, executor)]
        finally:
            executor.close()
    for a, b in zip(logs["local"], logs["process"]):
        assert np.array_equal(a.ego, b.ego) and np.array_equal(a.agents.xy, b.agents.xy)
        assert [c.plan.waypoints.tobytes() for c in a.plan_calls] == [c.plan.waypoints.tobytes() for c in b.plan_calls]


def test_a_timed_out_episode_is_stopped_retried_and_reported(tmp_path):
    jobs = [EpisodeJob("intersection-v1", 0, PolicyRecipe("expert"))]
    for kind, workers in (("local", 1), ("process", 1)):
        executor = make_executor(kind, workers, timeout_s=0.3)
        try:
            (outcome,) = run_jobs(jobs, executor, retries=1)
        finally:
            executor.close()
        assert outcome.failure == "timeout: exceeded --episode-timeout 0.3 s" and outcome.attempts == 2, kind


# --- the command line, interrupted and killed --------------------------------------------------

ARGS = ("bench", "--policy", "expert", "--episodes", "6", "--seed", "10", "--time-limit", "6", "--no-calibrate",
        "--scenario", "intersection-v1", "--split", "dev")


def _cli(*args, **kwargs):
    return subprocess.run([sys.executable, "-m", "map_sim.cli", *args], capture_output=True, text=True, timeout=600, **kwargs)


def _default_sigint():
    # A process started from a background job inherits SIGINT ignored, and Python then never
    # raises KeyboardInterrupt: give the run the disposition a terminal's Ctrl-C meets.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start(out, *extra):
    return subprocess.Popen([sys.executable, "-m", "map_sim.cli", *ARGS, "--out", str(out), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_default_sigint)


def _lines(out):
    path = out / "episodes.jsonl"
    return path.read_text().splitlines() if path.exists() else []


def _wait_for_lines(out, n, proc, limit_s=300):
    deadline = time.monotonic() + limit_s
    while len(_lines(out)) < n:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline
        time.sleep(0.05)


def _children(pid):
    """PIDs of the processes whose parent is ``pid`` (from /proc)."""
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as fh:
                    fields = fh.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(entry))
    return out


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    out = tmp_path_factory.mktemp("clean")
    r = _cli(*ARGS, "--out", str(out))
    assert r.returncode == 0, r.stderr
    return comparable_summary(json.loads((out / "summary.json").read_text())), _lines(out)


def _seeds(out):
    return [json.loads(x)["seed"] for x in _lines(out)]


def test_sigint_stops_cleanly_and_the_resume_completes_the_same_run(tmp_path, clean):
    out = tmp_path / "run"
    proc = _start(out, "--workers", "2")
    _wait_for_lines(out, 1, proc)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    assert "interrupted: " in stderr and "rerun the same command to resume" in stderr and "Traceback" not in stderr
    kept, kept_lines = _seeds(out), _lines(out)
    assert 1 <= len(kept) < 6 and kept == list(range(10, 10 + len(kept)))  # written in seed order
    assert f"interrupted: {len(kept)} of 6 episodes finished" in stderr
    r = _cli(*ARGS, "--out", str(out), "--workers", "2")
    assert r.returncode == 0, r.stderr
    assert _seeds(out) == list(range(10, 16)) and _lines(out)[: len(kept)] == kept_lines  # kept, not rerun
    assert comparable_summary(json.loads((out / "summary.json").read_text())) == clean[0]


def test_sigterm_stops_like_sigint(tmp_path):
    out = tmp_path / "run"
    proc = _start(out)
    _wait_for_lines(out, 1, proc)
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "interrupted: " in stderr and "Traceback" not in stderr


def test_a_killed_worker_is_replaced_and_its_episode_rerun(tmp_path, clean):
    out = tmp_path / "run"
    proc = _start(out, "--workers", "2")
    _wait_for_lines(out, 1, proc)
    workers = [p for p in _children(proc.pid) if "spawn_main" in open(f"/proc/{p}/cmdline").read()]
    assert len(workers) == 2
    os.kill(workers[0], signal.SIGKILL)
    _, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr
    assert _seeds(out) == list(range(10, 16))
    assert comparable_summary(json.loads((out / "summary.json").read_text())) == clean[0]


def test_a_line_cut_by_sigkill_is_detected_and_that_episode_rerun(tmp_path, clean):
    out = tmp_path / "run"
    out.mkdir()
    r = _cli(*ARGS, "--out", str(out))
    assert r.returncode == 0
    text = (out / "episodes.jsonl").read_text()
    (out / "episodes.jsonl").write_text(text[: len(text) - len(_lines(out)[-1]) // 2 - 1])  # half the last line
    r = _cli(*ARGS, "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "recovered:" in r.stdout and "episodes.jsonl:6: incomplete last line dropped" in " ".join(r.stdout.split())
    assert _seeds(out) == list(range(10, 16))
    assert comparable_summary(json.loads((out / "summary.json").read_text())) == clean[0]


def test_failures_are_listed_and_the_exit_code_says_so(tmp_path):
    out = tmp_path / "run"
    r = _cli(*ARGS[:4], "2", *ARGS[5:], "--out", str(out), "--episode-timeout", "0.2", "--retries", "1")
    assert r.returncode == 1
    assert "failed: expert seed 10 after 2 attempt(s): timeout: exceeded --episode-timeout 0.2 s" in " ".join(r.stderr.split())
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] == 0 and [f["seed"] for f in summary["failures"]] == [10, 11]


def test_a_worker_that_died_idle_is_replaced_before_its_next_job():
    from map_sim.runs.executors import ProcessExecutor

    executor = ProcessExecutor(1)
    try:
        executor._slots[0].process.kill()
        executor._slots[0].process.join(5)
        job = EpisodeJob("intersection-v1", 0, PolicyRecipe("expert"), RunConfig(time_limit_s=0.5))
        (outcome,) = run_jobs([job], executor)
        assert outcome.ok and outcome.attempts == 1 and outcome.worker == "process-1"
    finally:
        executor.close()


def test_dagger_collection_is_the_same_on_a_process_pool(tmp_path):
    from map_sim.dataset import SampleSet, collect

    for kind, workers in (("local", 1), ("process", 2)):
        executor = make_executor(kind, workers)
        try:
            collect("intersection-v1", 2, 6, tmp_path / kind, executor, SHORT, driver="constant-velocity")
        finally:
            executor.close()
    a, b = SampleSet.open(tmp_path / "local"), SampleSet.open(tmp_path / "process")
    assert len(a) == len(b) > 0
    batch_a, batch_b = a.batch(np.arange(len(a))), b.batch(np.arange(len(b)))
    assert all(np.array_equal(batch_a[k], batch_b[k]) for k in batch_a)


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("address, message", [
    ("127.0.0.1:{port}", "--ray-address: cannot connect to 127.0.0.1:{port} (nothing answers at 127.0.0.1:{port} within 5 s"),
    ("nohost", "--ray-address: expected HOST:PORT or ray://HOST:PORT, got 'nohost'"),
])
def test_a_ray_address_with_no_cluster_is_one_line_at_once(tmp_path, address, message):
    from tests.cli_runner import assert_one_line_error, invoke

    port = _free_port()  # nothing listens there
    started = time.monotonic()
    result = invoke("bench", "--scenario", "intersection", "--episodes", "1", "--no-calibrate",
                    "--ray-address", address.format(port=port), "--out", tmp_path)
    assert_one_line_error(result, message.format(port=port))
    assert time.monotonic() - started < 30  # Ray alone waits minutes for a cluster that is not there
    assert not (tmp_path / "summary.json").exists()


@pytest.mark.parametrize("auth_mode, hint", [(None, True), ("token", False)])
def test_a_cluster_that_refuses_the_run_says_that_token_auth_may_be_why(tmp_path, monkeypatch, auth_mode, hint):
    """Something answers at the address but Ray cannot join it (a cluster in token mode joined
    without RAY_AUTH_MODE=token fails so, with a message that does not say why)."""
    import socket

    import map_sim.runs
    from tests.cli_runner import assert_one_line_error, invoke

    def refused(*args):
        raise ConnectionError("Failed to connect to Ray cluster")

    monkeypatch.setattr(map_sim.runs, "make_executor", refused)
    if auth_mode:
        monkeypatch.setenv("RAY_AUTH_MODE", auth_mode)
    else:
        monkeypatch.delenv("RAY_AUTH_MODE", raising=False)
    with socket.create_server(("127.0.0.1", 0)) as server:
        address = f"127.0.0.1:{server.getsockname()[1]}"
        result = invoke("bench", "--scenario", "intersection", "--episodes", "1", "--no-calibrate",
                        "--ray-address", address, "--out", tmp_path)
    line = assert_one_line_error(result, f"--ray-address: cannot connect to {address} (Failed to connect to Ray cluster)")
    assert ("needs RAY_AUTH_MODE=token here" in line) == hint


@pytest.mark.slow
def test_a_ray_cluster_started_apart_gives_the_local_executor_s_episodes(tmp_path, monkeypatch):
    """``ray start --head`` in another process, joined by address as ``--ray-address`` does
    (Ray 2.60 starts it with token authentication: the client needs RAY_AUTH_MODE=token)."""
    ray_cli = os.path.join(os.path.dirname(sys.executable), "ray")
    port = _free_port()
    subprocess.run([ray_cli, "start", "--head", f"--port={port}", "--num-cpus=2", "--include-dashboard=false",
                    "--disable-usage-stats"], check=True, capture_output=True)
    try:
        monkeypatch.setenv("RAY_AUTH_MODE", "token")
        cluster = _bench(tmp_path, "ray", 2, ("constant-velocity",), 2, f"127.0.0.1:{port}")["constant-velocity"]
    finally:
        subprocess.run([ray_cli, "stop", "--force"], capture_output=True)
    local = _bench(tmp_path, "local", 1, ("constant-velocity",), 2)["constant-velocity"]
    assert cluster["executor"]["address"] == f"127.0.0.1:{port}" and cluster["completed"] == 2
    a, b = comparable_summary(cluster), comparable_summary(local)
    assert a == b, {k: (a.get(k), b.get(k)) for k in a.keys() | b.keys() if a.get(k) != b.get(k)}
