"""The calibration baselines give the scale: the expert is safe and finishes, constant velocity not."""

import pytest

from map_sim.bench import BenchRun, run_bench
from map_sim.runs import PolicyRecipe, make_executor


def _bench(tmp_path, policy, episodes):
    executor = make_executor("local")
    try:
        return run_bench("intersection", [BenchRun(PolicyRecipe(policy), tmp_path / policy)], episodes, 0, executor)[policy]["metrics"]
    finally:
        executor.close()


@pytest.mark.parametrize("episodes", [pytest.param(8, id="8-episodes"), pytest.param(40, id="40-episodes", marks=pytest.mark.slow)])
def test_expert_is_safe_and_constant_velocity_clearly_worse(tmp_path, episodes):
    expert = _bench(tmp_path, "expert", episodes)
    cv = _bench(tmp_path, "constant-velocity", episodes)
    assert expert["collision_rate"]["mean"] < 0.10
    assert expert["route_completion"]["mean"] > 0.8
    assert cv["success_rate"]["mean"] < expert["success_rate"]["mean"] - 0.3
    assert cv["score"]["mean"] < expert["score"]["mean"]
