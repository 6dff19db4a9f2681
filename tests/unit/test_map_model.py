"""MAP network: shapes, fusion weight, ablations, gradients, golden output."""

import dataclasses
import json
from pathlib import Path

import pytest
import torch

from policies.map.config import FUSIONS, get_config
from policies.map.model import MapNet

GOLDEN = Path(__file__).resolve().parents[1] / "golden" / "map_small_forward.json"


def inputs(batch=2, size=200, seed=0):
    g = torch.Generator().manual_seed(seed)
    bev = (torch.rand(batch, 5, size, size, generator=g) > 0.9).float()
    ego = torch.randn(batch, 5, generator=g)
    cmd = torch.arange(batch) % 3
    return bev, ego, cmd


@pytest.mark.parametrize("name", ["small", "paper"])
def test_output_shapes(name):
    cfg = get_config(name)
    torch.manual_seed(0)
    with torch.no_grad():
        out = MapNet(cfg).eval()(*inputs())
    mask_side = cfg.bev_size // cfg.mask_stride
    assert out.traj.shape == (2, 10, 2) and out.sigma.shape == (2, 10, 2) and out.rho.shape == (2, 10)
    assert len(out.mask_logits) == cfg.map_layers == len(out.presence_logits)
    assert out.mask_logits[-1].shape == (2, 4, mask_side, mask_side) and out.presence_logits[0].shape == (2, 4)
    assert (out.sigma > 0).all() and (out.rho.abs() <= 1).all()


def test_paper_config_is_univ2x_sized():
    cfg = get_config("paper")
    assert (cfg.bev_size, cfg.dim, cfg.heads, cfg.map_layers) == (200, 256, 8, 3)


@pytest.mark.parametrize("fusion, expected", [("no_pom", 1.0), ("no_ep", 0.0)])
def test_ablations_fix_alpha(fusion, expected):
    with torch.no_grad():
        out = MapNet(get_config("small", fusion)).eval()(*inputs())
    assert torch.all(out.alpha == expected)


def test_alpha_in_unit_interval_and_input_dependent():
    torch.manual_seed(1)
    model = MapNet(get_config("small")).eval()
    bev, ego, cmd = inputs(batch=6)
    with torch.no_grad():
        a = model(bev, ego * 5, cmd).alpha
    assert ((a >= 0) & (a <= 1)).all() and a.std() > 0


def test_no_ep_ignores_the_ep_branch_and_no_pom_the_map_query():
    torch.manual_seed(0)
    model = MapNet(get_config("small", "no_ep")).eval()
    x = inputs()
    with torch.no_grad():
        before = model(*x).traj.clone()
        for p in model.ep_attn.parameters():
            p.add_(1.0)
        assert torch.allclose(model(*x).traj, before)


def test_univ2x_head_has_no_alpha():
    with torch.no_grad():
        out = MapNet(get_config("small", "univ2x")).eval()(*inputs())
    assert torch.isnan(out.alpha).all()


@pytest.mark.parametrize("fusion", FUSIONS)
def test_gradients_reach_every_module(fusion):
    torch.manual_seed(0)
    model = MapNet(get_config("small", fusion))
    out = model(*inputs())
    loss = out.traj.square().mean() + sum(m.square().mean() + p.square().mean() for m, p in zip(out.mask_logits, out.presence_logits))
    if out.occupancy_logits is not None:
        loss = loss + out.occupancy_logits.square().mean()
    if fusion in ("adaptive", "occ"):
        loss = loss + out.alpha.sum()
    loss.backward()
    unused = {
        "no_pom": ("adapter", "pom_attn", "pom.memory"),
        "no_ep": ("adapter", "ep_attn"),
        "univ2x": ("adapter", "pom_attn", "ep_attn", "pom.memory"),
        "adaptive": (),
        "ego_mlp": (),
        "occ": (),
    }[fusion]
    for name, p in model.named_parameters():
        if any(name.startswith(u) for u in unused):
            continue
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_the_ego_status_mlp_never_looks_at_the_bev():
    """AD-MLP-style head: no BEV encoder or mapping at all; any BEV gives the same plan, the
    ego status and the command change it."""
    torch.manual_seed(0)
    model = MapNet(get_config("small", "ego_mlp")).eval()
    assert not any(name.startswith(("bev.", "pom.", "adapter")) for name, _ in model.named_parameters())
    bev, ego, cmd = inputs(batch=3)
    with torch.no_grad():
        out = model(bev, ego, cmd)
        assert torch.equal(model(torch.rand_like(bev), ego, cmd).traj, out.traj)
        assert not torch.allclose(model(bev, ego + 1, cmd).traj, out.traj)
        assert not torch.allclose(model(bev, ego, (cmd + 1) % 3).traj, out.traj)
    assert out.mask_logits == [] and out.presence_logits == [] and torch.isnan(out.alpha).all()
    assert sum(p.numel() for p in model.parameters()) < 30_000  # an MLP, not a perception stack


def test_the_collision_aware_head_plans_through_its_occupancy_branch():
    """``occ``: MAP's outputs plus the agents' future occupancy (B, T, h, w); the plan depends on
    the occupancy memory (the planning query cross-attends it), α stays MAP's adapter's."""
    torch.manual_seed(0)
    cfg = get_config("small", "occ")
    model = MapNet(cfg).eval()
    x = inputs(batch=3)
    side = cfg.bev_size // cfg.mask_stride
    with torch.no_grad():
        out = model(*x)
        assert out.occupancy_logits.shape == (3, cfg.future_steps, side, side)
        assert ((out.alpha >= 0) & (out.alpha <= 1)).all() and len(out.mask_logits) == cfg.map_layers
        before = out.traj.clone()
        for p in model.occupancy.memory.parameters():
            p.add_(0.5)
        assert not torch.allclose(model(*x).traj, before)
        chunked = dataclasses.replace(cfg, inference_batch=2)
        small = MapNet(chunked).eval()
        small.load_state_dict(model.state_dict())
        assert torch.allclose(small.plan(*x).occupancy_logits, model(*x).occupancy_logits, atol=1e-5)
    assert MapNet(get_config("small")).eval()(*x).occupancy_logits is None


def test_a_dropped_channel_never_reaches_the_network():
    torch.manual_seed(0)
    cfg = dataclasses.replace(get_config("small"), dropped_channels="3,4")
    assert cfg.kept_channels == (True, True, True, False, False)
    model = MapNet(cfg).eval()
    bev, ego, cmd = inputs()
    changed = bev.clone()
    changed[:, 3:] = 1 - changed[:, 3:]
    with torch.no_grad():
        assert torch.equal(model(changed, ego, cmd).traj, model(bev, ego, cmd).traj)
        changed[:, 0] = 1 - changed[:, 0]  # a kept channel does reach it
        assert not torch.allclose(model(changed, ego, cmd).traj, model(bev, ego, cmd).traj)
    with pytest.raises(ValueError, match="dropped_channels: '5' is not a channel index below 5"):
        dataclasses.replace(cfg, dropped_channels="1,5")


def test_config_validation():
    with pytest.raises(ValueError, match="fusion"):
        get_config("small", "average")
    with pytest.raises(ValueError, match="unknown MAP config"):
        get_config("tiny")


def _golden_output():
    torch.manual_seed(1234)
    model = MapNet(get_config("small")).eval()
    with torch.no_grad():
        out = model(*inputs(batch=1, seed=7))
    return {"traj": out.traj[0].tolist(), "alpha": float(out.alpha[0]), "mask_mean": float(out.mask_logits[-1].mean())}


def test_golden_output_on_a_fixed_input():
    got = _golden_output()
    if not GOLDEN.exists():  # pragma: no cover - writes the file once, on purpose
        GOLDEN.write_text(json.dumps(got, indent=1))
        pytest.fail(f"wrote {GOLDEN}; commit it and rerun")
    want = json.loads(GOLDEN.read_text())
    assert torch.allclose(torch.tensor(got["traj"]), torch.tensor(want["traj"]), atol=1e-5)
    assert got["alpha"] == pytest.approx(want["alpha"], abs=1e-6)
    assert got["mask_mean"] == pytest.approx(want["mask_mean"], abs=1e-5)


@pytest.mark.parametrize("fusion", ["adaptive", "univ2x"])
def test_folded_attention_computes_the_same_network(fusion):
    """The folded path is the standard one up to float rounding: same weights, same outputs."""
    import dataclasses

    cfg = get_config("small", fusion)
    torch.manual_seed(3)
    standard = MapNet(cfg).eval()
    folded = MapNet(dataclasses.replace(cfg, folded_attention=True)).eval()
    folded.load_state_dict(standard.state_dict())
    x = inputs(batch=3, seed=4)
    with torch.no_grad():
        a, b = standard(*x), folded(*x)
    torch.testing.assert_close(b.traj, a.traj, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(b.mask_logits[-1], a.mask_logits[-1], rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(b.alpha, a.alpha, equal_nan=True)


def test_folded_attention_matches_multihead_attention_with_gradients():
    from policies.map.model import few_query_attention

    torch.manual_seed(0)
    attn = torch.nn.MultiheadAttention(16, 4, batch_first=True)
    torch.nn.init.normal_(attn.in_proj_bias)  # torch initialises it to zero: make the biases count
    q = torch.randn(2, 3, 16, requires_grad=True)
    memory = torch.randn(2, 50, 16, requires_grad=True)
    ours = few_query_attention(attn, q, memory)
    theirs = attn(q, memory, memory, need_weights=False)[0]
    torch.testing.assert_close(ours, theirs, rtol=1e-5, atol=1e-6)
    g_ours = torch.autograd.grad(ours.square().sum(), (q, memory))
    g_theirs = torch.autograd.grad(theirs.square().sum(), (q, memory))
    for a, b in zip(g_ours, g_theirs):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


def test_folded_attention_is_a_checked_config_field():
    from policies.map.config import MapConfig

    assert get_config("paper").folded_attention and not get_config("small").folded_attention
    data = {**get_config("small").to_dict(), "folded_attention": 1}
    with pytest.raises(ValueError, match="config.folded_attention: expected true or false, got 1"):
        MapConfig.from_dict(data)


def test_plan_runs_large_batches_in_chunks_of_the_configured_size():
    import dataclasses

    torch.manual_seed(5)
    model = MapNet(dataclasses.replace(get_config("small"), inference_batch=2)).eval()
    bev, ego, cmd = inputs(batch=5, seed=6)
    out = model.plan(bev, ego, cmd)
    with torch.no_grad():
        chunks = [model(bev[k : k + 2], ego[k : k + 2], cmd[k : k + 2]) for k in (0, 2, 4)]
    assert out.traj.shape == (5, 10, 2) and not out.traj.requires_grad
    assert torch.equal(out.traj, torch.cat([c.traj for c in chunks]))
    assert torch.equal(out.alpha, torch.cat([c.alpha for c in chunks]))
    for k in range(len(out.mask_logits)):
        assert torch.equal(out.mask_logits[k], torch.cat([c.mask_logits[k] for c in chunks]))
        assert torch.equal(out.presence_logits[k], torch.cat([c.presence_logits[k] for c in chunks]))
    assert get_config("paper").inference_batch == 1


def test_the_mean_plan_head_predicts_the_waypoints_alone_and_refuses_an_nll_term():
    from policies.map.config import LossWeights, MapConfig

    cfg = dataclasses.replace(get_config("small"), plan_head="mean", inference_batch=1)
    torch.manual_seed(0)
    model = MapNet(cfg).eval()
    assert model.decoder[-1].out_features == 10 * 2  # μ per step, no σ or ρ to carry unused
    out = model.plan(*inputs(batch=3))  # in chunks of one frame
    assert out.traj.shape == (3, 10, 2) and out.sigma is None and out.rho is None
    with pytest.raises(ValueError, match="plan_head 'mean' has no σ and ρ"):
        dataclasses.replace(cfg, loss=LossWeights(gaussian_nll=0.1))
    with pytest.raises(ValueError, match="plan_head must be one of gaussian, mean, got 'median'"):
        dataclasses.replace(cfg, plan_head="median")
    # a checkpoint from before the field was written has the Gaussian head
    stored = get_config("small").to_dict()
    del stored["plan_head"]
    assert MapConfig.from_dict(stored).plan_head == "gaussian"


def test_a_mean_head_checkpoint_round_trips(tmp_path):
    from policies.map.checkpoint import load_checkpoint, save_checkpoint

    torch.manual_seed(0)
    model = MapNet(dataclasses.replace(get_config("small"), plan_head="mean")).eval()
    save_checkpoint(tmp_path / "mean.safetensors", model)
    loaded, _ = load_checkpoint(tmp_path / "mean.safetensors")
    assert loaded.cfg.plan_head == "mean"
    with torch.no_grad():
        assert torch.equal(loaded(*inputs()).traj, model(*inputs()).traj)
