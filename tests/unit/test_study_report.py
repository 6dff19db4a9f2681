"""STUDY.md from hand-made results: every cell, spread and ranking computed by hand."""

from pathlib import Path

import pytest

from map_sim.study.report import closed_tables, head_means, open_tables, ranking_lines, write_report
from map_sim.study.suites import QUICK


def _summary(success, collision, time_limits=0, episodes=10):
    metric = lambda m: {"mean": m, "ci95": [max(0.0, m - 0.1), min(1.0, m + 0.1)], "n": episodes}  # noqa: E731
    return {
        "split": "test", "episodes": episodes, "completed": episodes, "seed": 200000, "terminations": {"time_limit": time_limits},
        "metrics": {"success_rate": metric(success), "collision_rate": metric(collision),
                    "at_fault_collision_rate": metric(collision), "offroad_rate": metric(0.0), "route_completion": metric(0.5)},
    }


def _open(l2, collision=1.0, score=-2.0):
    return {"l2": {"avg": l2}, "collision_rate": {"avg": collision}, "offroad_rate": {"avg": 0.0}, "score": score,
            "sequences": ["a", "b"], "frames": 40}


CLOSED = {"expert": _summary(1.0, 0.0), "map/seed0": _summary(0.2, 0.5, time_limits=3), "map/seed1": _summary(0.4, 0.3),
          "univ2x-head/seed0": _summary(0.1, 0.2), "univ2x-head/seed1": _summary(0.1, 0.2)}
OPENED = {"constant-velocity": _open(6.0), "map/seed0": _open(1.0, score=-1.0), "map/seed1": _open(2.0, score=-2.0),
          "univ2x-head/seed0": _open(3.0), "univ2x-head/seed1": _open(3.5)}


def test_closed_rows_carry_their_intervals_and_heads_their_spread_across_seeds():
    lines = closed_tables("intersection-v2", CLOSED)
    assert lines[0] == "### intersection-v2: closed loop, test split, 10 episodes from seed 200000"
    assert not any("share" in line for line in lines)  # every row drove every episode
    assert "| map/seed0 | 10 | 0.20 [0.10, 0.30] | 0.50 [0.40, 0.60] | 0.50 [0.40, 0.60] | 0.00 [0.00, 0.10] | 0.50 [0.40, 0.60] | 3 |" in lines
    # success 0.2 and 0.4: mean 0.3, sample sd sqrt(0.02) = 0.1414; collisions 0.5 and 0.3: 0.4 ± 0.14
    assert "| map | 2 | 0.3 ± 0.14 | 0.4 ± 0.14 | 0.4 ± 0.14 | 0 ± 0 | 0.5 ± 0 |" in lines
    assert "| univ2x-head | 2 | 0.1 ± 0 | 0.2 ± 0 | 0.2 ± 0 | 0 ± 0 | 0.5 ± 0 |" in lines
    assert not any(line.startswith("| expert | 1 |") for line in lines)  # baselines have no seeds


def test_seeds_that_shared_the_episodes_are_said_to_and_get_the_episode_noise_beside_their_spread():
    share = lambda k: {"of": 20, "every": 2, "from": k}  # noqa: E731
    rows = {"expert": _summary(1.0, 0.0, episodes=20),
            "map/seed0": {**_summary(0.2, 0.5), "share": share(0)}, "map/seed1": {**_summary(0.4, 0.3), "share": share(1)}}
    lines = closed_tables("intersection-v2", rows)
    assert lines[0] == "### intersection-v2: closed loop, test split, 20 episodes from seed 200000"
    assert any("seed k of n drives every n-th" in line for line in lines)
    assert any(line.startswith("| expert | 20 | ") for line in lines) and any(line.startswith("| map/seed1 | 10 | ") for line in lines)
    # pooled success (0.2 * 10 + 0.4 * 10) / 20 = 0.3; sqrt(0.3 * 0.7 / 10) = 0.1449
    assert "| map | 2 | 0.3 ± 0.14 | 0.4 ± 0.14 | 0.4 ± 0.14 | 0 ± 0 | 0.5 ± 0 | 0.14 |" in lines


def test_open_rows_and_spread():
    lines = open_tables("intersection-v2", OPENED)
    assert "(2 sequences, 40 samples; mean of 2.5 / 3.5 / 4.5 s)" in lines[0]
    assert "| map/seed0 | 1 | 1 | 0 | -1 |" in lines
    assert "| map | 2 | 1.5 ± 0.71 | 1 ± 0 | 0 ± 0 | -1.5 ± 0.71 |" in lines


def test_heads_are_ranked_by_seed_means_and_the_orders_compared():
    means = head_means(CLOSED, OPENED)
    assert means["map"] == pytest.approx({"l2": 1.5, "success": 0.3, "collision": 0.4})
    (line,) = ranking_lines("intersection-v2", means)
    # L2: map 1.5 < univ2x 3.25; success: map 0.3 > univ2x 0.1 (agrees); collision: univ2x 0.2 < map 0.4 (disagrees)
    assert "by open-loop L2, map < univ2x-head; by closed-loop success, map > univ2x-head; by collision rate, " \
           "univ2x-head < map. The open-loop ranking agrees with the success ranking and **disagrees with** the " \
           "collision ranking" in line


def test_tied_heads_agree_only_with_a_tie():
    means = {"a": {"l2": 1.0, "success": 0.0, "collision": 0.1}, "b": {"l2": 2.0, "success": 0.0, "collision": 0.2},
             "c": {"l2": 3.0, "success": 0.5, "collision": 0.3}}
    (line,) = ranking_lines("f", means)
    assert "by closed-loop success, c > a = b;" in line
    assert "**disagrees with** the success ranking and agrees with the collision ranking" in line
    assert ranking_lines("f", {"a": means["a"]}) == []  # one head: nothing to rank


def test_the_report_holds_the_recipe_the_tables_and_the_figure(tmp_path):
    path = write_report(QUICK, tmp_path / "STUDY.md", {"intersection-v2": CLOSED}, {"intersection-v2": OPENED},
                        ["map-sim study --quick"], {"map-sim": "0.1.0"})
    text = path.read_text()
    assert "| 1 | dagger-1: 3 from 1010 | 1 | 0.0003 | 3 | round 0 |" in text  # TINY's fine-tune round
    assert "- Closed loop: 4 test episodes of intersection-v2 per row; open loop: the expert's first 1 test episodes" in text
    assert ("each trained by recipe `tiny` (`map_sim/study/recipe.py`; config `small`, plan head `gaussian` with σ and ρ "
            "supervised by a Gaussian NLL at weight 0.1, DAgger labels by `expert`)") in text
    assert "| map/seed1 | 10 | 0.40 [0.30, 0.50]" in text and "| univ2x-head/seed1 | 3.5 |" in text
    assert "![intersection-v2: open-loop L2 against closed-loop collision rate](figures/intersection-v2-l2-vs-collision.png)" in text
    assert (tmp_path / "figures" / "intersection-v2-l2-vs-collision.png").read_bytes()[:4] == b"\x89PNG"
    import dataclasses

    shared = write_report(dataclasses.replace(QUICK, share_episodes=True), tmp_path / "shared" / "STUDY.md",
                          {"intersection-v2": CLOSED}, {"intersection-v2": OPENED}, ["map-sim study"], {}).read_text()
    assert "4 test episodes of intersection-v2 per cell, shared by each head's training seeds; open loop:" in shared
    from map_sim.study.recipe import DAGGER_8_NLL_CONSOLIDATED

    window = write_report(dataclasses.replace(QUICK, recipe=DAGGER_8_NLL_CONSOLIDATED), tmp_path / "window" / "STUDY.md",
                          {"intersection-v2": CLOSED}, {"intersection-v2": OPENED}, ["map-sim study"], {}).read_text()
    assert "| 9 | none (trains on expert, dagger-5, dagger-6, dagger-7, dagger-8 only) | 1 | 0.0003 | 3 | round 8 |" in window
    assert "plan head `gaussian` with σ and ρ supervised by a Gaussian NLL at weight 0.1, DAgger labels by `expert`)" in window


def test_alpha_is_tabulated_by_command_and_band_for_rows_that_report_it():
    from map_sim.study.report import alpha_figure, alpha_table

    g = lambda calls, mean, sd: {"calls": calls, "mean": mean, "sd": sd}  # noqa: E731
    rows = {**CLOSED, "map/seed0": {**CLOSED["map/seed0"], "planner_info": {"alpha": {
        "left": {"all": g(3, 0.4, 0.1), "stopped": g(1, 0.3, 0.0), "cruising": g(2, 0.45, 0.05)}}}}}
    lines = alpha_table("f", rows)
    assert "| policy | command | all | stopped | slow | cruising |" in lines
    assert "| map/seed0 | left | 0.40 ± 0.10 (3) | 0.30 ± 0.00 (1) | – | 0.45 ± 0.05 (2) |" in lines
    assert sum(line.startswith("| map/seed0") or line.startswith("| univ2x") for line in lines) == 1
    assert alpha_table("f", CLOSED) == [] and alpha_figure(Path("unused.png"), "f", CLOSED) is None


def test_a_sweep_is_tabulated_per_level_with_the_spread_across_seeds(tmp_path):
    from map_sim.study.report import sweep_figure, sweep_table
    from map_sim.study.suites import Sweep

    sweep = Sweep("speed-noise", "observation.ego_status.speed_noise", ("0", "2"))
    alpha = {"planner_info": {"alpha": {"left": {"all": {"calls": 1, "mean": 0.2, "sd": 0}, "slow": {"calls": 1, "mean": 0.2, "sd": 0}},
                                        "right": {"all": {"calls": 3, "mean": 0.6, "sd": 0}, "slow": {"calls": 1, "mean": 0.4, "sd": 0},
                                                  "cruising": {"calls": 2, "mean": 0.7, "sd": 0}}}}}
    cells = {
        "0": {"closed": {"map/seed0": {**_summary(0.4, 0.2), **alpha}, "map/seed1": _summary(0.6, 0.2),
                         "constant-velocity": _summary(0.1, 0.5)},
              "open": {"map/seed0": _open(1.0), "map/seed1": _open(2.0), "constant-velocity": _open(5.0)}},
        "2": {"closed": {"map/seed0": _summary(0.1, 0.6), "map/seed1": _summary(0.3, 0.4), "constant-velocity": _summary(0.0, 0.9)},
              "open": {"map/seed0": _open(3.0), "map/seed1": _open(3.0), "constant-velocity": _open(9.0)}},
    }
    lines = sweep_table(sweep, cells, "intersection-v2", 50)
    assert lines[0].startswith("### speed-noise (`--set observation.ego_status.speed_noise=LEVEL`): 50 test episodes")
    assert "| map | success | 0.5 ± 0.14 | 0.2 ± 0.14 |" in lines
    assert "| map | collision | 0.2 ± 0 | 0.5 ± 0.14 |" in lines
    assert "| map | α (all calls) | 0.5 ± 0 | – |" in lines  # (0.2·1 + 0.6·3) / 4, one seed traced
    assert "| map | α (slow, 0.5–5 m/s) | 0.3 ± 0 | – |" in lines  # (0.2·1 + 0.4·1) / 2: both commands, one band
    assert "| map | α (cruising, 5+ m/s) | 0.7 ± 0 | – |" in lines  # right's calls alone
    assert "| constant-velocity | open-loop L2 m | 5 ± 0 | 9 ± 0 |" in lines
    assert sweep_figure(tmp_path / "sweep.png", sweep, cells).read_bytes()[:4] == b"\x89PNG"


def test_the_training_phase_cost_is_summed_from_what_each_round_and_collection_kept(tmp_path):
    import dataclasses
    import json

    from map_sim.study.report import training_table
    from map_sim.study.runner import training_cost

    expert = tmp_path / "train" / "expert-data" / "expert"
    expert.mkdir(parents=True)
    (expert / "COMPLETE").touch()
    (expert / "meta.json").write_text(json.dumps({"elapsed_s": 1800.0}))
    head = tmp_path / "train" / "map" / "seed0"
    (head / "data" / "dagger-1").mkdir(parents=True)
    (head / "data" / "dagger-1" / "COMPLETE").touch()
    (head / "data" / "dagger-1" / "meta.json").write_text(json.dumps({"elapsed_s": 900.0}))
    (head / "data" / "dagger-2").mkdir()  # unfinished: no marker, not counted
    (head / "data" / "dagger-2" / "meta.json").write_text(json.dumps({"elapsed_s": 5.0}))
    (head / "round0.safetensors.COMPLETE").write_text(json.dumps({"train_s": 3600.0}))
    (head / "round1.safetensors.COMPLETE").touch()  # a marker from before times were kept
    suite = dataclasses.replace(QUICK, heads=("map",), training_seeds=(0,))
    cost = training_cost(suite, tmp_path)
    assert cost == {"expert-data": {"collect_s": 1800.0, "unknown": 0},
                    "map": {0: {"train_s": 3600.0, "collect_s": 900.0, "rounds": 2, "unknown": 1}}}
    lines = training_table(cost)
    assert "| map | 1 | 2 | 1.00 | 0.25 | 1.25 |" in lines
    assert "| expert episodes (round 0, shared) | | | | 0.50 | 0.50 |" in lines
    assert "Total: **1.75 h** and 1 round(s) or collection(s) whose time was not kept (finished before times were recorded)." in lines


def test_heads_whose_seeds_share_the_episodes_are_also_paired_with_their_seeds_pooled(tmp_path):
    import dataclasses

    from map_sim.study.report import paired_table
    from map_sim.study.runner import paired_results
    from tests.unit.test_compare import write_run

    suite = dataclasses.replace(QUICK, families=("intersection-v2",), share_episodes=True)  # map, univ2x-head; seeds 0, 1
    base = tmp_path / "closed" / "intersection-v2"
    # seed 0 drives episodes 0 and 2, seed 1 episodes 1 and 3
    write_run(base / "map" / "seed0", [1, 1], [0.5] * 2, seeds=[0, 2])
    write_run(base / "map" / "seed1", [1, 0], [0.5] * 2, seeds=[1, 3])
    write_run(base / "univ2x-head" / "seed0", [0, 1], [0.5] * 2, seeds=[0, 2], policy="univ2x-head")
    write_run(base / "univ2x-head" / "seed1", [0, 0], [0.5] * 2, seeds=[1, 3], policy="univ2x-head")
    rows = paired_results(suite, tmp_path)["intersection-v2"]
    assert [(h, ref, seed, len(c.paired)) for h, ref, seed, c in rows] == [
        ("univ2x-head", "map", 0, 2), ("univ2x-head", "map", 1, 2), ("univ2x-head", "map", "pooled", 4)]
    success = next(r for r in rows[2][3].rates if r.name == "success")
    assert (success.a, success.b, success.only_a, success.only_b) == (3, 1, 2, 0)  # episodes 0 and 1
    assert "| univ2x-head | map | pooled | 4 | 3 → 1 | 2 / 0 | 0.5 |" in "\n".join(paired_table("intersection-v2", rows))
    assert [seed for _, _, seed, _ in paired_results(dataclasses.replace(suite, share_episodes=False), tmp_path)["intersection-v2"]] == [0, 1]


def test_the_paper_s_questions_are_answered_from_the_pooled_pairs_where_there_are_any():
    from map_sim.compare import RateComparison, RunComparison, mcnemar_p
    from map_sim.study.report import question_lines

    def pair(a, b, only_a, only_b, n=100):
        rate = RateComparison("collision", a, b, only_a, only_b, mcnemar_p(only_a, only_b))
        return RunComparison("A", "B", "intersection-v2", tuple(range(n)), (), (), (), (rate,), (), {})

    lines = question_lines({
        "intersection-v2": [("univ2x-head", "map", 0, pair(5, 9, 1, 5, 34)),  # a seed's share says the opposite...
                            ("univ2x-head", "map", "pooled", pair(20, 10, 15, 5)),  # ...the pooled pair is the answer
                            ("map-occ", "map", 0, pair(10, 9, 4, 3))],
        "roundabout-v2": [("map-occ", "map", 0, pair(12, 3, 10, 1))],
    })
    unshared = question_lines({"intersection-v2": [("univ2x-head", "map", 0, pair(5, 9, 1, 5)), ("univ2x-head", "map", 1, pair(5, 5, 2, 2))]})
    assert [line.split("episodes (")[1].split(";")[0] for line in unshared] == ["training seed 0", "training seed 1"]
    assert mcnemar_p(15, 5) < 0.05 < mcnemar_p(4, 3)
    assert lines == [
        "- MAP's collision weakness (the paper: MAP collides more than UniV2X), intersection-v2: map 20 and univ2x-head 10 of "
        f"100 episodes (seeds pooled; only map 15, only univ2x-head 5; exact McNemar p = {mcnemar_p(15, 5):.2g}): "
        "**reproduces: MAP collides more** at p < 0.05.",
        "- the collision-aware MAP as its fix, intersection-v2: map 10 and map-occ 9 of 100 episodes (training seed 0; only "
        "map 4, only map-occ 3; exact McNemar p = 1): **not separable** at p < 0.05.",
        "- the collision-aware MAP as its fix, roundabout-v2: map 12 and map-occ 3 of 100 episodes (training seed 0; only "
        f"map 10, only map-occ 1; exact McNemar p = {mcnemar_p(10, 1):.2g}): **fixes it: the collision-aware MAP collides less** at p < 0.05.",
    ]
