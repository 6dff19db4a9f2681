"""Noisy expert: the expert's plan plus a seeded, ramped Ornstein-Uhlenbeck lateral offset."""

import dataclasses

import numpy as np
import pytest

from policies.baselines.expert import ExpertPolicy
from policies.baselines.noisy_expert import NoiseConfig, NoisyExpertPolicy


def test_plan_is_the_expert_plan_shifted_left_by_the_ramped_offset(intersection_observation):
    noisy = NoisyExpertPolicy(NoiseConfig(sigma_m=0.6, tau_s=3.0, ramp_s=1.0))
    noisy.reset(3)
    plan = noisy.act(intersection_observation)
    clean = ExpertPolicy().act(intersection_observation).waypoints
    d = plan.info["offset_m"]
    # t = 0.5 s is half-way up the 1 s ramp; from t = 1 s on the whole offset applies.
    np.testing.assert_allclose(plan.waypoints[:, 0], clean[:, 0])
    np.testing.assert_allclose(plan.waypoints[:, 1] - clean[:, 1], [d / 2] + [d] * 9, atol=1e-12)


def test_offset_is_deterministic_by_seed_and_differs_across_seeds(intersection_observation):
    def offsets(seed):
        p = NoisyExpertPolicy()
        p.reset(seed)
        return [p.act(intersection_observation).info["offset_m"] for _ in range(3)]

    assert offsets(5) == offsets(5)
    assert offsets(5) != offsets(6)


def test_offset_has_the_configured_spread_and_correlation():
    # The OU recursion alone (no observation needed): stationary std sigma, lag-1 correlation
    # exp(-dt/tau) at the 0.5 s plan period.
    p = NoisyExpertPolicy(NoiseConfig(sigma_m=0.6, tau_s=3.0))
    xs = []
    for seed in range(200):
        p.reset(seed)
        xs.append([p.offset_m] + [p.step_offset() for _ in range(40)])
    x = np.asarray(xs)
    assert x.std() == pytest.approx(0.6, rel=0.05)
    lag1 = np.corrcoef(x[:, :-1].ravel(), x[:, 1:].ravel())[0, 1]
    assert lag1 == pytest.approx(np.exp(-0.5 / 3.0), abs=0.02)


def test_offset_advances_by_the_time_between_plan_calls(intersection_observation):
    # At a 10 Hz planner the second call is 0.1 s later: one OU transition over 0.1 s, not 0.5 s.
    obs = intersection_observation
    p = NoisyExpertPolicy()
    p.reset(4)
    p.act(obs)
    second = p.act(dataclasses.replace(obs, time=obs.time + 0.1)).info["offset_m"]
    ref = NoisyExpertPolicy()
    ref.reset(4)
    ref.step_offset(0.5)
    assert second == pytest.approx(ref.step_offset(0.1), abs=1e-12)
