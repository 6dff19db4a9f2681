"""Every registered policy honours the Policy protocol on a real observation."""

import dataclasses

import numpy as np
import pytest

from map_sim.policy import check_policy, make_policy, policy_names
from map_sim.registry import UnknownNameError
from map_sim.types import Plan


def test_builtin_policies_are_registered():
    assert {"expert", "constant-velocity"} <= set(policy_names())


REPLAY_ONLY = ("log-replay",)  # they drive a replayed log's ego: contract-tested on spd-replay


def _untrained_weights(cls, folder):
    """A checkpoint of freshly initialised weights for a learned head that ships none: the
    contract is about the protocol, not the weights."""
    import dataclasses

    import torch

    from policies.map.checkpoint import save_checkpoint
    from policies.map.config import get_config
    from policies.map.model import MapNet

    config = get_config("paper" if cls.name == "map-paper" else "small", cls.fusion)
    torch.manual_seed(0)
    path = folder / f"{cls.name}.safetensors"
    save_checkpoint(path, MapNet(dataclasses.replace(config, cooperative=cls.cooperative)))
    return path


@pytest.mark.parametrize("name", [n for n in policy_names() if n not in REPLAY_ONLY])
def test_policy_contract(name, intersection_observation, tmp_path):
    from map_sim.policy import GROUP
    from map_sim.registry import load_entry_point

    cls = load_entry_point(GROUP, name)
    unshipped = getattr(cls, "shipped_file", "") is None
    policy = make_policy(name, _untrained_weights(cls, tmp_path) if unshipped else None)
    obs = intersection_observation
    if getattr(policy, "bev_channels", len(obs.channels)) == len(obs.channels) + 1:  # trained with --bev-signals
        obs = dataclasses.replace(obs, bev=np.concatenate([obs.bev, np.zeros_like(obs.bev[:1])]),
                                  channels=(*obs.channels, "signals"))
    plan = check_policy(policy, obs)
    assert isinstance(plan, Plan) and plan.waypoints.shape == (10, 2)
    assert policy.name == name or (unshipped and policy.name.startswith(f"{name}@"))  # named by its weights


def test_unknown_policy_lists_valid_names():
    with pytest.raises(UnknownNameError, match="valid: .*constant-velocity.*expert"):
        make_policy("mapp")


class _Bad:
    name = "bad"
    needs_privileged = False

    def reset(self, seed):
        pass

    def act(self, obs):
        return Plan(np.full((10, 2), np.nan))


def test_check_policy_rejects_nan_plans(intersection_observation):
    with pytest.raises(ValueError, match="bad: invalid plan: waypoints contain NaN"):
        check_policy(_Bad(), intersection_observation)


def test_check_policy_requires_privileged_data_when_declared(intersection_observation):
    expert = make_policy("expert")
    obs = intersection_observation
    stripped = type(obs)(obs.time, obs.bev, obs.channels, obs.can_bus)
    with pytest.raises(ValueError, match="needs privileged"):
        check_policy(expert, stripped)


def test_log_replay_refuses_a_scenario_without_a_log(intersection_observation):
    with pytest.raises(ValueError, match="intersection-v1 has no log .*spd-replay"):
        make_policy("log-replay").act(intersection_observation)
