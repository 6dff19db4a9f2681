"""The calibration baselines give the scale: the expert is safe and finishes, constant velocity not."""

import pytest

from map_sim.bench import BenchRun, run_bench
from map_sim.runs import PolicyRecipe, make_executor


def _bench(tmp_path, episodes):
    """Both baselines on seeds 0 … episodes-1, as one list of jobs on a two-worker pool (the
    episodes are the same on any executor: test_executors)."""
    executor = make_executor("process", 2)
    try:
        runs = [BenchRun(PolicyRecipe(p), tmp_path / p) for p in ("expert", "constant-velocity")]
        summaries = run_bench("intersection-v1", runs, episodes, 0, executor, split="dev")
    finally:
        executor.close()
    return summaries["expert"]["metrics"], summaries["constant-velocity"]["metrics"]


@pytest.mark.parametrize("episodes", [pytest.param(8, id="8-episodes"), pytest.param(40, id="40-episodes", marks=pytest.mark.slow)])
def test_expert_is_safe_and_constant_velocity_clearly_worse(tmp_path, episodes):
    expert, cv = _bench(tmp_path, episodes)
    assert expert["collision_rate"]["mean"] < 0.10
    assert expert["route_completion"]["mean"] > 0.8
    assert cv["success_rate"]["mean"] < expert["success_rate"]["mean"] - 0.3
    assert cv["score"]["mean"] < expert["score"]["mean"]
