"""Every registered Gymnasium env passes gymnasium's checker and is deterministic by seed."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from map_sim.envs import register_envs
from map_sim.scenarios import scenario_ids

ENV_IDS = register_envs()


def test_one_env_per_scenario():
    assert len(ENV_IDS) == len(scenario_ids()) and "map_sim/Intersection-v1" in ENV_IDS


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_check_env(env_id, request):
    # A replay needs an SPD root: the exported one-sequence tree (from a dev seed).
    kwargs = {"scenario_options": {"spd_root": str(request.getfixturevalue("small_spd"))}, "split": "dev"} if env_id == "map_sim/SpdReplay-v1" else {}
    env = gym.make(env_id, **kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any checker warning fails the test
        check_env(env.unwrapped, skip_render_check=True)
    env.close()


def _rollout(env, seed, steps=6):
    obs, info = env.reset(seed=seed)
    action = np.stack([np.arange(1, 11) * 4.0, np.zeros(10)], -1).astype(np.float32)
    out = [obs["ego_status"].copy()]
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(action)
        out.append(np.append(obs["ego_status"], reward))
        if terminated or truncated:
            break
    return obs, np.concatenate(out)


def test_same_seed_same_episode():
    env = gym.make("map_sim/Intersection-v1")
    obs_a, a = _rollout(env, 11)
    obs_b, b = _rollout(env, 11)
    _, c = _rollout(env, 12)
    assert np.array_equal(a, b) and np.array_equal(obs_a["bev"], obs_b["bev"])
    assert not np.array_equal(a[: len(c)], c[: len(a)])
    env.close()


def test_nan_action_is_counted_not_used():
    env = gym.make("map_sim/Intersection-v1")
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.full((10, 2), np.nan, np.float32))
    assert info["plan_invalid"] and "NaN" in info["plan_problem"]
    env.close()


def test_a_replay_env_without_its_root_says_how_to_give_one():
    with pytest.raises(ValueError, match="scenario_options=\\{'spd_root': ROOT\\}"):
        gym.make("map_sim/SpdReplay-v1")
