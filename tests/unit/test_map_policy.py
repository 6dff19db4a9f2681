"""MapPolicy: the Policy protocol around the network, batched path, exposed alpha and masks."""

import numpy as np
import pytest
import torch

from map_sim.policy import fallback_plan
from map_sim.rollout import ClosedLoop
from map_sim.scenarios import get_scenario
from policies.map.config import get_config
from policies.map.model import MapNet
from policies.map.policy import MapNoEpPolicy, MapPolicy, shipped_checkpoint


@pytest.fixture(scope="module")
def observations():
    loop = ClosedLoop(get_scenario("intersection-v1"))
    loop.reset(2)
    obs = [loop.observe(False)]
    for _ in range(2):
        loop.advance(fallback_plan(5.0))
        obs.append(loop.observe(False))
    loop.close()
    return obs


def test_batched_and_single_calls_agree(observations):
    torch.manual_seed(0)
    policy = MapPolicy.from_model(MapNet(get_config("small")))
    batch = policy.act_batch(observations)
    for obs, plan in zip(observations, batch):
        single = policy.act(obs)
        assert single.waypoints.shape == (10, 2)
        assert np.allclose(single.waypoints, plan.waypoints, atol=1e-4)
        assert 0.0 <= plan.info["alpha"] <= 1.0 and plan.info["map_masks"].shape == (4, 50, 50)


def test_wrong_bev_shape_is_rejected(observations):
    policy = MapPolicy.from_model(MapNet(get_config("small")))
    obs = observations[0]
    small = type(obs)(obs.time, obs.bev[:, :100, :100], obs.channels, obs.can_bus)
    with pytest.raises(ValueError, match=r"BEV shape \(5, 100, 100\)"):
        policy.act(small)


def test_shipped_checkpoint_loads_and_plans(observations):
    policy = MapPolicy()
    assert policy.model.cfg.fusion == "adaptive" and not policy.needs_privileged
    assert policy.info["history"][-1]["epoch"] >= 1
    plan = policy.act(observations[-1])
    assert np.isfinite(plan.waypoints).all()


def test_fusion_mismatch_is_an_error():
    with pytest.raises(ValueError, match="trained with fusion 'adaptive', not 'no_ep'"):
        MapNoEpPolicy(checkpoint=shipped_checkpoint("map"))


def test_the_paper_size_head_takes_only_paper_size_weights(tmp_path):
    import torch

    from policies.map.checkpoint import save_checkpoint
    from policies.map.config import get_config
    from policies.map.model import MapNet
    from policies.map.policy import MapPaperPolicy

    with pytest.raises(FileNotFoundError, match="no shipped checkpoint for map-paper: pass --checkpoint"):
        MapPaperPolicy()
    with pytest.raises(ValueError, match="a 'small' config, not 'paper'"):
        MapPaperPolicy(checkpoint=shipped_checkpoint("map"))
    torch.manual_seed(0)
    save_checkpoint(tmp_path / "paper.safetensors", MapNet(get_config("paper")))
    assert MapPaperPolicy(checkpoint=tmp_path / "paper.safetensors").model.cfg.dim == 256


def test_the_sumo_trained_head_ships_weights_that_read_the_signals_channel(observations):
    """map-sumo's shipped file is MAP trained with the signals channel: 6 BEV channels. It plans
    on an observation that has one (here highway-env's, with an empty sixth channel) and
    names --bev-signals on one that does not."""
    from policies.map.policy import MapSumoPolicy

    policy = MapSumoPolicy()
    assert policy.checkpoint.name == "map-small-sumo-intersection.safetensors"
    assert policy.bev_channels == 6 and policy.model.cfg.fusion == "adaptive"
    obs = observations[-1]
    with_signals = type(obs)(obs.time, np.concatenate([obs.bev, np.zeros_like(obs.bev[:1])]),
                             (*obs.channels, "signals"), obs.can_bus)
    assert np.isfinite(policy.act(with_signals).waypoints).all()
    with pytest.raises(ValueError, match="needs --bev-signals"):
        policy.act(obs)
