"""`map-sim study` end to end on a suite of one head, one training seed and single episodes:
it trains, evaluates closed and open loop, writes STUDY.md, and a rerun redoes nothing."""

import json

import pytest

from map_sim.study.recipe import Collection, Recipe, Round
from map_sim.study.report import closed_tables
from map_sim.study.suites import Suite, Sweep
from tests.cli_runner import assert_one_line_error, invoke

MICRO = Suite(
    "micro",
    train_scenario="intersection-v2",
    families=("intersection-v2", "spd-replay-v1@intersection-v2"),
    heads=("map",),
    baselines=("constant-velocity",),
    training_seeds=(0,),
    # seed 1008 trains, 1009 validates (seed % 10 == 9); 1010 is driven by round 0
    recipe=Recipe("micro", (Round((Collection("expert", 2, 1008),), 1, 1e-3),
                            Round((Collection("dagger-1", 1, 1010),), 1, 3e-4, 3, True))),
    episodes=1,
    openloop_episodes=1,
    sweeps=(Sweep("speed-noise", "observation.ego_status.speed_noise", ("0", "3")),),
    sweep_family="intersection-v2",
    sweep_episodes=1,
)


@pytest.fixture
def micro(monkeypatch):
    import map_sim.study.suites

    monkeypatch.setitem(map_sim.study.suites.SUITES, "micro", MICRO)


def test_a_study_trains_evaluates_reports_and_resumes_without_redoing_anything(tmp_path, micro):
    root = tmp_path / "study"
    first = invoke("study", "--suite", "micro", "--out", root, "--workers", "1", "--threads", "1")
    assert first.exit_code == 0, first.stderr
    checkpoint = root / "train" / "map" / "seed0" / "round1.safetensors"
    summary = json.loads((root / "closed" / "intersection-v2" / "map" / "seed0" / "summary.json").read_text())
    assert summary["split"] == "test" and summary["episodes"] == 1 and summary["checkpoint"] == str(checkpoint)
    alpha = summary["planner_info"]["alpha"]  # every planner call traced: MAP's α by command
    assert all(0 < group["all"]["mean"] < 1 for group in alpha.values())
    opened = json.loads((root / "open" / "intersection-v2" / "map" / "seed0.json").read_text())
    assert opened["checkpoint"] == str(checkpoint) and opened["l2"]["avg"] > 0
    text = (root / "STUDY.md").read_text()
    assert "| map/seed0 |" in text and "| constant-velocity |" in text and "| map | 1 |" in text
    # the training phase's cost, from what each round and collection kept
    assert json.loads((checkpoint.parent / "round1.safetensors.COMPLETE").read_text())["train_s"] > 0
    assert json.loads((root / "train" / "expert-data" / "expert" / "meta.json").read_text())["elapsed_s"] > 0
    assert "## Training phase" in text and "| map | 1 | 2 |" in text
    assert (root / "figures" / "intersection-v2-l2-vs-collision.png").exists()
    # the exported test episode driven again, as a replay: same seeds of the same split
    replayed = json.loads((root / "closed" / "spd-replay-v1@intersection-v2" / "map" / "seed0" / "summary.json").read_text())
    assert replayed["scenario"] == "spd-replay-v1" and replayed["episodes"] == 1 and replayed["split"] == "test"
    assert replayed["scenario_options"]["spd_root"] == str((root / "open" / "intersection-v2" / "spd").resolve())
    assert not (root / "open" / "spd-replay-v1@intersection-v2").exists()  # its open loop is its source's
    assert "### spd-replay-v1@intersection-v2: the exported test episodes of intersection-v2 replayed" in text
    assert (root / "figures" / "spd-replay-v1@intersection-v2-l2-vs-collision.png").exists()
    assert "MAP's α by command and speed" in text and (root / "figures" / "intersection-v2-alpha.png").exists()
    noisy = root / "sensitivity" / "intersection-v2" / "speed-noise" / "3"
    assert json.loads((noisy / "map" / "seed0" / "summary.json").read_text())["config"]["observation"]["ego_status"]["speed_noise"] == 3
    assert json.loads((noisy / "constant-velocity.json").read_text())["settings"]["ego_status"]["speed_noise"] == 3
    assert not (noisy / "expert").exists()
    unperturbed = root / "sensitivity" / "intersection-v2" / "unperturbed"  # its level 0: the run every sweep shares
    assert (unperturbed / "map" / "seed0" / "summary.json").exists() and not (noisy.parent / "0").exists()
    assert "### speed-noise (`--set observation.ego_status.speed_noise=LEVEL`)" in text
    assert (root / "figures" / "sweep-speed-noise.png").exists()

    weights, opened_at = checkpoint.read_bytes(), (root / "open" / "intersection-v2" / "map" / "seed0.json").stat().st_mtime_ns
    again = invoke("study", "--suite", "micro", "--out", root, "--workers", "1", "--threads", "1")
    assert again.exit_code == 0, again.stderr
    last = len(MICRO.recipe.rounds) - 1
    assert f"round {last}: kept" in again.stdout and "collect " not in again.stdout and "train " not in again.stdout
    assert checkpoint.read_bytes() == weights
    assert (root / "open" / "intersection-v2" / "map" / "seed0.json").stat().st_mtime_ns == opened_at


def test_evaluating_an_untrained_suite_names_the_train_phase(tmp_path, micro):
    r = invoke("study", "--suite", "micro", "--phase", "closed", "--out", tmp_path, "--workers", "1")
    assert_one_line_error(r, "round1.safetensors: map seed 0 is not trained",
                          "run the train phase first (map-sim study --suite micro --phase train)")


@pytest.mark.parametrize(("args", "message"), [
    (("--suite", "nope"), "--suite: unknown suite 'nope'; valid: quick, full"),
    (("--phase", "nope"), "--phase: unknown phase 'nope'; valid: train, closed, open, sensitivity, report, all, plan"),
    (("--phase", "train", "--device", "cuda:99"), "--device: cuda:99: "),  # no CUDA here, or not 100 devices
])
def test_bad_flags_are_refused_in_one_line(tmp_path, args, message):
    assert_one_line_error(invoke("study", "--out", tmp_path / "study", *args), message)
    assert not (tmp_path / "study").exists()  # refused before anything was written


COOPERATIVE = Suite(
    "micro-v2x",
    train_scenario="intersection-v2",
    families=("intersection-v2",),
    heads=("map-v2x-boxes",),
    baselines=("constant-velocity",),
    training_seeds=(0,),
    recipe=MICRO.recipe,
    episodes=1,
    openloop_episodes=1,
    sweeps=(Sweep("v2x-latency", "observation.v2x.channel.latency_ms", ("0", "300")),
            Sweep("speed-noise", "observation.ego_status.speed_noise", ("0", "3"))),
    sweep_family="intersection-v2",
    sweep_episodes=1,
)


def test_a_cooperative_head_is_trained_driven_and_swept_over_its_own_link(tmp_path, monkeypatch):
    import map_sim.study.suites

    monkeypatch.setitem(map_sim.study.suites.SUITES, "micro-v2x", COOPERATIVE)
    root = tmp_path / "study"
    r = invoke("study", "--suite", "micro-v2x", "--out", root, "--workers", "1", "--threads", "1")
    assert r.exit_code == 0, r.stderr
    assert json.loads((root / "train" / "map-v2x-boxes" / "seed0" / "recipe.json").read_text())["v2x"] == "boxes"
    closed = json.loads((root / "closed" / "intersection-v2" / "map-v2x-boxes" / "seed0" / "summary.json").read_text())
    assert closed["v2x"]["payload"] == "boxes" and closed["v2x"]["received_bytes_per_s"] > 0
    assert "v2x" not in json.loads((root / "closed" / "intersection-v2" / "constant-velocity" / "summary.json").read_text())
    # open loop on the exported replays, it hears their roadside units too; the baseline does not
    assert json.loads((root / "open" / "intersection-v2" / "map-v2x-boxes" / "seed0.json").read_text())["settings"] == {"v2x": "boxes"}
    assert json.loads((root / "open" / "intersection-v2" / "constant-velocity.json").read_text())["settings"] == {}
    late = root / "sensitivity" / "intersection-v2" / "v2x-latency" / "300"
    assert json.loads((late / "map-v2x-boxes" / "seed0" / "summary.json").read_text())["config"]["observation"]["v2x"] == {
        "payload": "boxes", "channel": {"latency_ms": 300.0, "loss": 0.0, "burst": 1.0, "bandwidth_bps": None, "range_m": None}}
    assert not (late / "constant-velocity").exists()  # it reads no link: not swept over one
    noisy = json.loads((root / "sensitivity" / "intersection-v2" / "speed-noise" / "3" / "map-v2x-boxes" / "seed0" / "summary.json").read_text())
    assert noisy["config"]["observation"]["v2x"]["payload"] == "boxes"  # other sweeps keep its link
    text = (root / "STUDY.md").read_text()
    assert "### The V2X link" in text and (root / "figures" / "v2x-cost.png").exists()



def _pretend_trained(root, suite, head, seeds, weights):
    """Put ``weights`` where the train phase leaves ``head``'s final checkpoint of each seed."""
    from map_sim.study.runner import head_checkpoint

    for seed in seeds:
        path = head_checkpoint(suite, root, head, seed)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(weights.read_bytes())


def test_training_seeds_that_share_the_episodes_drive_a_part_each_and_pool_to_one_run(tmp_path):
    # Seed 0 gets the shipped map's weights, seed 1 its round 0's: the pooled row must score
    # exactly the episodes each set of weights drives when run over all four on its own.
    from policies.map.policy import packaged_checkpoint

    from map_sim.bench import BenchRun, episode_statistics, run_bench
    from map_sim.results import comparable_summary
    from map_sim.runs import PolicyRecipe
    from map_sim.runs.executors import LocalExecutor
    from map_sim.study.runner import closed_phase, closed_results

    shared = Suite("micro-shared", train_scenario="intersection-v2", families=("intersection-v2",), heads=("map",),
                   baselines=("constant-velocity",), training_seeds=(0, 1), recipe=MICRO.recipe, episodes=4,
                   openloop_episodes=1, share_episodes=True)
    root = tmp_path / "study"
    weights = [packaged_checkpoint("map-small-intersection.safetensors"), packaged_checkpoint("map-round0-small-intersection.safetensors")]
    for seed, path in enumerate(weights):
        _pretend_trained(root, shared, "map", (seed,), path)
    closed_phase(shared, root, LocalExecutor())

    def episodes(directory):
        return [json.loads(line) for line in (directory / "episodes.jsonl").read_text().splitlines()]

    base = root / "closed" / "intersection-v2"
    seeds = {row: [r["seed"] for r in episodes(base / row)] for row in ("map/seed0", "map/seed1", "constant-velocity")}
    assert seeds == {"map/seed0": [200000, 200002], "map/seed1": [200001, 200003],
                     "constant-velocity": [200000, 200001, 200002, 200003]}
    rows = closed_results(shared, root)["intersection-v2"]
    assert list(rows) == ["constant-velocity", "map/seed0", "map/seed1", "map (seeds pooled)"]
    assert rows["map/seed1"]["share"] == {"of": 4, "every": 2, "from": 1} and rows["map/seed1"]["episodes"] == 2
    assert rows["map/seed1"]["seeds"] == [200001, 200003] and rows["map (seeds pooled)"]["seeds"] == [200000, 200001, 200002, 200003]
    alone = []
    for k, path in enumerate(weights):
        run_bench("intersection-v2", [BenchRun(PolicyRecipe.of("map", path), tmp_path / f"alone{k}")], 4, None,
                  LocalExecutor(), trace_planner=True)
        alone += [r for r in episodes(tmp_path / f"alone{k}") if (r["seed"] - 200000) % 2 == k]
    expected = episode_statistics(sorted(alone, key=lambda r: r["seed"]))
    pooled = rows["map (seeds pooled)"]
    assert pooled["episodes"] == pooled["completed"] == 4 and pooled["pooled_from"] == [rows["map/seed0"]["policy"], rows["map/seed1"]["policy"]]
    # Wall-clock metrics (latency, plans over budget) differ between any two runs of a loaded machine.
    assert comparable_summary(pooled)["metrics"] == comparable_summary(expected)["metrics"]
    for key in ("terminations", "planner_info"):
        assert pooled[key] == expected[key], key
    assert pooled["by_command"].keys() == expected["by_command"].keys()
    assert "| map (seeds pooled) | 4 |" in "\n".join(closed_tables("intersection-v2", rows))
    # A summary from before summaries recorded their seeds: one line naming it, and the closed
    # phase rewrites it from the episodes kept (nothing driven again).
    old = base / "map" / "seed1" / "summary.json"
    old.write_text(json.dumps({k: v for k, v in json.loads(old.read_text()).items() if k != "seeds"}))
    with pytest.raises(ValueError, match=r"map/seed1/summary\.json: no field 'seeds' .*rerun the closed phase"):
        closed_results(shared, root)
    closed_phase(shared, root, LocalExecutor())
    assert closed_results(shared, root)["intersection-v2"]["map (seeds pooled)"]["seeds"] == pooled["seeds"]


def test_a_cooperative_head_drives_only_families_with_roadside_units(tmp_path):
    from map_sim.study.runner import family_rows

    suite = Suite("micro-units", train_scenario="intersection-v2", families=("intersection-v2", "roundabout-v2"),
                  heads=("map", "map-v2x-bev"), baselines=("constant-velocity",), training_seeds=(0,), recipe=MICRO.recipe,
                  episodes=1, openloop_episodes=1)
    for head in suite.heads:
        path = tmp_path / "train" / head / "seed0" / "round1.safetensors"
        path.parent.mkdir(parents=True)
        path.write_bytes(b"")  # the rows are chosen before any weights are read
    assert suite.drives("spd-replay-v1@intersection-v2", "map-v2x-bev") and not suite.drives("roundabout-v2", "map-v2x-bev")
    assert [r[0] for r in family_rows(suite, tmp_path, "intersection-v2")] == ["constant-velocity", "map", "map-v2x-bev"]
    assert [r[0] for r in family_rows(suite, tmp_path, "roundabout-v2")] == ["constant-velocity", "map"]


def test_open_loop_rows_are_scored_on_the_executors_workers_as_in_process(tmp_path):
    from map_sim.runs.executors import LocalExecutor, ProcessExecutor
    from map_sim.study.runner import exported_spd, scored_open_loop

    spd, sequences = exported_spd(MICRO, tmp_path, "intersection-v2", LocalExecutor())
    rows = [("constant-velocity", None), ("map", None), ("univ2x-head", None)]
    items = lambda base: [(p, tmp_path / base / f"{p}.json", p, ckpt, None) for p, ckpt in rows]  # noqa: E731
    local = scored_open_loop(items("local"), spd, sequences)
    pool = ProcessExecutor(2)
    try:
        pooled = scored_open_loop(items("pool"), spd, sequences, pool)
    finally:
        pool.close()
    timeless = lambda results: [{k: v for k, v in r.items() if not k.startswith("plan_latency")} for r in results]  # noqa: E731
    assert timeless(pooled) == timeless(local) and [r["policy"] for r in pooled] == [p for p, _ in rows]
    assert json.loads((tmp_path / "pool" / "map.json").read_text()) == pooled[1]  # written as it came back
    again = scored_open_loop(items("pool"), spd, sequences, ProcessExecutor(1))  # read back, nothing scored
    assert again == pooled
    with pytest.raises(RuntimeError, match=r"nope\.json: scoring map open loop failed: .*"):
        scored_open_loop([("map", tmp_path / "nope.json", "map", None, None)], spd, ["no-such-sequence"])
    assert not (tmp_path / "nope.json").exists()


def test_a_shipped_weights_suite_trains_nothing_and_drives_the_files_that_ship(tmp_path):
    import dataclasses

    from policies.map.policy import shipped_checkpoint

    from map_sim.policy import file_sha256
    from map_sim.runs.executors import LocalExecutor
    from map_sim.study.runner import closed_phase, train_phase

    shipped = dataclasses.replace(MICRO, name="micro-shipped", families=("intersection-v2",), sweeps=(), sweep_family="",
                                  sweep_episodes=0, shipped_weights=True)
    root = tmp_path / "study"
    assert train_phase(shipped, root) == {("map", 0): shipped_checkpoint("map")}
    assert not (root / "train").exists()
    rows = closed_phase(shipped, root, LocalExecutor())["intersection-v2"]
    assert rows["map/seed0"]["checkpoint_sha256"] == file_sha256(shipped_checkpoint("map"))
    unshipped = dataclasses.replace(shipped, heads=("map", "map-paper"))
    with pytest.raises(FileNotFoundError, match="map-paper ships none yet"):
        train_phase(unshipped, root)


def test_a_suite_of_heads_alone_is_evaluated_paired_and_reported(tmp_path):
    import dataclasses

    from map_sim.results import package_versions
    from map_sim.runs.executors import LocalExecutor
    from map_sim.study import runner
    from map_sim.study.report import write_report

    heads = dataclasses.replace(MICRO, name="micro-heads", families=("intersection-v2",), heads=("map", "univ2x-head"),
                                baselines=(), sweeps=(), sweep_family="", sweep_episodes=0, shipped_weights=True)
    root = tmp_path / "study"
    closed = runner.closed_phase(heads, root, LocalExecutor())
    assert list(closed["intersection-v2"]) == ["map/seed0", "univ2x-head/seed0"]
    opened = runner.open_phase(heads, root, LocalExecutor())
    paired = runner.paired_results(heads, root)
    assert [(h, ref, seed) for h, ref, seed, _ in paired["intersection-v2"]] == [("univ2x-head", "map", 0)]
    report = write_report(heads, root / "STUDY.md", closed, opened, ["map-sim study --suite micro-heads"], package_versions(),
                          paired=paired).read_text()
    assert "- Baselines: none." in report and "paired by episode" in report
