"""The evaluation's cost counted before it runs (``map-sim study --phase plan``), on a suite
whose every episode and sequence is counted by hand, at round costs."""

import pytest

from map_sim.study import budget
from map_sim.study.recipe import TINY
from map_sim.study.runner import sweep_dir
from map_sim.study.suites import Suite, Sweep

NOISE = Sweep("speed-noise", "observation.ego_status.speed_noise", ("0", "1"))
BIAS = Sweep("speed-bias", "observation.ego_status.speed_bias", ("0", "2"))
DROPOUT = Sweep("road-dropout", "observation.perception.dropout", ("0.05", "0.5"))
SUITE = Suite("counted", train_scenario="intersection-v2", families=("intersection-v2",), heads=("map",),
              baselines=("expert", "constant-velocity"), training_seeds=(0, 1, 2), recipe=TINY, episodes=10,
              openloop_episodes=2, sweeps=(NOISE, BIAS, DROPOUT), sweep_family="intersection-v2", sweep_episodes=3,
              share_episodes=True, sweep_seeds=(0,))


@pytest.fixture
def round_costs(monkeypatch):
    monkeypatch.setattr(budget, "CLOSED_EPISODE_S", {"intersection-v2": {"learned": 1.0, "expert": 2.0, "constant-velocity": 0.5}})
    monkeypatch.setattr(budget, "OPEN_SEQUENCE_S", {"intersection-v2": (3.0, 1.0)})


def test_every_episode_and_sequence_of_the_evaluation_is_counted_once(round_costs):
    work = budget.evaluation_work(SUITE)
    assert [(w.what, w.rows, w.units, w.seconds) for w in work] == [
        # map's three seeds share the 10 episodes (4 + 3 + 3 at 1 s), the baselines drive all 10
        ("10 test episodes", 5, 30, 10 * 1.0 + 10 * 2.0 + 10 * 0.5),
        ("export (expert)", 1, 2, 2 * 2.0),
        # map's three seeds and constant velocity on 2 sequences: the first row builds the rasters (3 s)
        ("2 sequences", 4, 8, 2 * (3.0 + 3 * 1.0)),
        # seed 0 and constant velocity at both levels, 3 episodes each
        ("speed-noise: 2 levels x 3 episodes", 2, 12, 2 * 3 * (1.0 + 0.5)),
        ("speed-noise: open loop, 2 levels", 2, 8, 2 * (3.0 + 3 * 1.0)),
        # level 0 is the unperturbed run speed-noise drove: only level 2 is new; its rasters are cached
        ("speed-bias: 2 levels x 3 episodes", 2, 6, 3 * (1.0 + 0.5)),
        ("speed-bias: open loop, 2 levels", 2, 4, 4 * 1.0),
        ("road-dropout: 2 levels x 3 episodes", 2, 6, 3 * (1.0 + 0.5)),  # 0.05 is the default
    ]
    assert budget.wall_hours(work, workers=2) == pytest.approx((35 + 4 + 12 + 9 + 12 + 4.5 + 4 + 4.5) / 2 / 3600)


def test_the_sweeps_share_one_unperturbed_run(tmp_path):
    assert sweep_dir(tmp_path, "intersection-v2", NOISE, "0") == sweep_dir(tmp_path, "intersection-v2", DROPOUT, "0.05")
    assert sweep_dir(tmp_path, "intersection-v2", NOISE, "0").name == "unperturbed"
    assert sweep_dir(tmp_path, "intersection-v2", DROPOUT, "0.5") == tmp_path / "sensitivity" / "intersection-v2" / "road-dropout" / "0.5"


def test_the_sweeps_run_only_the_named_heads_and_seeds():
    import dataclasses

    suite = dataclasses.replace(SUITE, heads=("map", "univ2x-head"), sweep_heads=("univ2x-head",))
    assert [row for row in suite.rows() if suite.swept(NOISE, *row)] == [("constant-velocity", None), ("univ2x-head", 0)]
    with pytest.raises(ValueError, match=r"sweep_heads \('ad-mlp',\) must be among the heads"):
        dataclasses.replace(SUITE, sweep_heads=("ad-mlp",))


def test_the_full_suite_is_planned_within_its_two_hours():
    # at the measured costs (benchmarks/study_episode_cost.py): the budget issue 17 sets
    from map_sim.study.suites import FULL

    assert budget.wall_hours(budget.evaluation_work(FULL), workers=2) <= 2.0


def test_the_plan_says_where_the_training_stands_and_creates_nothing(tmp_path):
    from tests.cli_runner import invoke

    result = invoke("study", "--suite", "quick", "--phase", "plan", "--out", tmp_path / "quick")
    assert result.exit_code == 0, result.stderr
    assert "0 of 4 chains finished, 0 being trained now" in result.stdout and "not started" in result.stdout
    assert "estimated wall time on 2 worker(s)" in result.stdout
    assert not (tmp_path / "quick").exists()


def test_a_paper_config_head_costs_its_planning_share_times_the_measured_factor():
    from map_sim.study.suites import PAPER

    closed = {w.family: w.seconds for w in budget.closed_work(PAPER)}
    # 100 episodes of map at 1.16 s; of map-paper at 0.28 s (constant velocity's) + 0.88 s x 143.4 / 18.6
    assert closed["intersection-v2"] == pytest.approx(100 * 1.16 + 100 * (0.28 + 0.88 * 143.4 / 18.6))
    scored = [w for w in budget.open_work(PAPER) if w.what == "20 sequences"][0]
    # the first row builds the rasters (2.19 - 0.40 s a sequence), each row then 0.40 s times its factor
    assert scored.seconds == pytest.approx(20 * (0.40 * (1 + 143.4 / 18.6) + 2.19 - 0.40))
