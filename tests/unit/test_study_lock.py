"""One process per training directory (``map_sim.study.lock``): a second is refused, naming
the holder; a shared collection is waited for; a killed holder leaves nothing locked; and the
study's train phase moves past a chain another process trains, so the same command started
twice splits the work."""

import dataclasses
import subprocess
import sys
import threading
import time

import pytest

from map_sim.study.lock import WorkdirBusy, held, held_by
from map_sim.study.recipe import COMPLETE, run_recipe
from map_sim.study.runner import head_dir, train_phase, training_progress
from map_sim.study.suites import QUICK
from tests.unit.test_study_recipe import TWO_ROUNDS, recorded  # noqa: F401 (a fixture)

HOLD = """
import sys, time
from map_sim.study.lock import held
with held(sys.argv[1]):
    print("in", flush=True)
    sys.stdin.readline()  # hold until told
    print("out", flush=True)
"""


def hold(directory):
    """Another process holding ``directory`` until its stdin gets a line."""
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(directory)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline() == "in\n"
    return proc


@pytest.fixture
def holder(tmp_path):
    proc = hold(tmp_path / "chain")
    yield proc
    proc.kill()
    proc.wait()


def test_a_held_directory_is_refused_naming_its_holder_and_freed_when_the_holder_is_killed(tmp_path, holder):
    with pytest.raises(WorkdirBusy, match=rf"chain: being trained by another process \(pid {holder.pid}\)"):
        with held(tmp_path / "chain"):
            pass
    holder.kill()
    holder.wait()
    with held(tmp_path / "chain"):  # the kernel dropped the dead holder's lock
        pass


def test_a_waiting_process_starts_only_once_the_holder_is_done(tmp_path, holder):
    holder.stdin.write("go\n")
    holder.stdin.flush()
    with held(tmp_path / "chain", wait=True):
        # the holder prints "out" before it lets go, so it must be on the pipe by now
        assert holder.stdout.readline() == "out\n"


def test_a_chain_another_process_trains_is_refused_before_anything_runs(tmp_path, holder, recorded):
    calls, _ = recorded
    with pytest.raises(WorkdirBusy, match=f"pid {holder.pid}"):
        run_recipe(TWO_ROUNDS, tmp_path / "chain", "intersection-v2", "adaptive", "map")
    assert calls == [] and not (tmp_path / "chain" / "recipe.json").exists()


def test_the_train_phase_moves_past_a_chain_another_process_trains(tmp_path, recorded):
    calls, _ = recorded
    suite = dataclasses.replace(QUICK, recipe=TWO_ROUNDS, heads=("map", "univ2x-head"), training_seeds=(0, 1))
    busy = head_dir(tmp_path / "train", "map", 1)
    lines = []
    with held(busy):
        done = train_phase(suite, tmp_path, on_event=lines.append)
    assert sorted(done) == [("map", 0), ("univ2x-head", 0), ("univ2x-head", 1)]
    assert any(line.startswith(f"  skipped: {busy}: being trained by another process") for line in lines)
    # the expert's episodes are collected once for all chains, and map seed 1 trained nothing
    assert [c[1] for c in calls if c[0] == "collect"].count("expert") == 1
    assert not (busy / "round0.safetensors").exists()
    assert sorted(train_phase(suite, tmp_path)) == [("map", 0), ("map", 1), ("univ2x-head", 0), ("univ2x-head", 1)]


def test_a_shared_collection_under_way_in_another_process_is_waited_for_and_kept(tmp_path, recorded):
    """While another process holds the shared expert data, a chain needing it waits; the
    collection that process finished is then kept, not collected a second time."""
    calls, _ = recorded
    proc = hold(tmp_path / "expert")
    try:
        chain = threading.Thread(target=run_recipe, args=(TWO_ROUNDS, tmp_path / "a", "intersection-v2", "adaptive", "map"),
                                 kwargs={"shared_data": tmp_path / "expert"})
        chain.start()
        time.sleep(0.5)  # ample time for a chain that did not wait to collect the expert data itself
        assert calls == []
        done = tmp_path / "expert" / "expert"
        done.mkdir()
        (done / "meta.json").write_text("{}")
        (done / COMPLETE).touch()  # as the other process leaves it
        proc.stdin.write("go\n")
        proc.stdin.flush()
        chain.join(timeout=60)
    finally:
        proc.kill()
        proc.wait()
    assert not chain.is_alive()
    assert [c[:2] for c in calls] == [("train", "round0.safetensors"), ("collect", "dagger-1a"), ("collect", "dagger-1b"),
                                      ("train", "round1.safetensors")]


def test_the_holder_of_a_directory_is_found_without_waiting_and_gone_once_it_exits(tmp_path, holder):
    assert held_by(tmp_path / "chain") == str(holder.pid)
    assert held_by(tmp_path / "never-held") is None and not (tmp_path / "never-held").exists()
    holder.kill()
    holder.wait()
    assert held_by(tmp_path / "chain") is None
    with held(tmp_path / "chain"):  # asking took nothing away
        pass


def test_the_training_progress_says_which_chains_are_finished_under_way_or_not_started(tmp_path, recorded):
    suite = dataclasses.replace(QUICK, recipe=TWO_ROUNDS, heads=("map", "univ2x-head"), training_seeds=(0, 1))
    train_phase(dataclasses.replace(suite, heads=("map",)), tmp_path)
    (head_dir(tmp_path / "train", "map", 1) / f"round1.safetensors.{COMPLETE}").unlink()  # as if stopped in round 1
    proc = hold(head_dir(tmp_path / "train", "univ2x-head", 0))
    try:
        progress = {(c.head, c.seed): (c.rounds_done, c.rounds, c.state) for c in training_progress(suite, tmp_path)}
    finally:
        proc.kill()
        proc.wait()
    assert progress == {("map", 0): (2, 2, "finished"), ("map", 1): (1, 2, "started"),
                        ("univ2x-head", 0): (0, 2, f"training now (pid {proc.pid})"), ("univ2x-head", 1): (0, 2, "not started")}
