"""map-sim collect -> SampleSet -> training -> checkpoint, on a two-episode dataset."""

import json

import numpy as np
import pytest
import torch

from map_sim.dataset import FIELDS, SampleSet, collect
from policies.map.checkpoint import load_checkpoint, read_metadata, save_checkpoint
from policies.map.config import get_config
from policies.map.model import MapNet
from policies.map.train import TrainConfig, train


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("data") / "ds"
    collect("intersection-v1", 2, 8, root)  # seed 8 trains, seed 9 validates
    return root


def test_layout_split_and_fields(dataset):
    meta = json.loads((dataset / "meta.json").read_text())
    assert meta["scenario"] == "intersection-v1" and meta["seeds"] == [8, 9] and meta["fields"] == list(FIELDS)
    train_set, val_set, everything = (SampleSet.open(dataset, s) for s in ("train", "val", None))
    assert len(train_set) + len(val_set) == len(everything) > 0
    b = val_set.batch(np.arange(min(4, len(val_set))))
    assert set(b["episode_seed"]) == {9}
    assert b["bev"].shape[1:] == (5, 200, 200) and set(np.unique(b["bev"])) <= {0, 1}
    assert b["masks"].shape[1:] == (4, 200, 200) and b["masks"][:, 0, 100, 100].all()  # ego on road
    assert b["future_xy"].shape[1:] == (10, 2) and b["obstacles"].shape[1:3] == (10, 16)


def test_future_is_the_driven_path_in_the_ego_frame(dataset):
    b = SampleSet.open(dataset).batch(np.arange(3))
    fut, valid = b["future_xy"], b["future_valid"]
    assert valid[0].all()
    # Moving forward: x grows along the horizon, and the first waypoint is speed × 0.5 s away.
    assert (np.diff(fut[0, :, 0]) >= -1e-6).all()
    assert np.linalg.norm(fut[0, 0]) == pytest.approx(b["ego_status"][0, 0] * 0.5, rel=0.15)


def test_collection_is_deterministic_by_seed(dataset, tmp_path):
    collect("intersection-v1", 1, 8, tmp_path / "again")
    a, b = SampleSet.open(dataset, "train"), SampleSet.open(tmp_path / "again")
    idx = np.arange(len(b))
    x, y = a.batch(idx), b.batch(idx)
    assert all(np.array_equal(x[k], y[k]) for k in ("bev", "masks", "future_xy", "obstacles"))


def test_collect_refuses_an_existing_dataset(dataset):
    with pytest.raises(FileExistsError, match="meta.json exists"):
        collect("intersection-v1", 1, 0, dataset)


def test_open_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="meta.json: not a collected dataset"):
        SampleSet.open(tmp_path)
    (tmp_path / "meta.json").write_text("{")
    with pytest.raises(ValueError, match="meta.json: malformed"):
        SampleSet.open(tmp_path)


def test_checkpoint_round_trip(tmp_path):
    torch.manual_seed(0)
    model = MapNet(get_config("small", "no_ep"))
    path = tmp_path / "m.safetensors"
    save_checkpoint(path, model, {"note": "x"})
    loaded, info = load_checkpoint(path)
    assert info == {"note": "x"} and loaded.cfg == model.cfg
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), loaded.state_dict().values()))
    # safetensors stores contiguous tensors; the loaded conv weights are channels-last again
    convs = [m.weight for m in loaded.modules() if isinstance(m, torch.nn.Conv2d)]
    assert convs and all(w.is_contiguous(memory_format=torch.channels_last) for w in convs)
    (tmp_path / "bad.safetensors").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="bad.safetensors: not a safetensors checkpoint"):
        read_metadata(tmp_path / "bad.safetensors")


def test_training_is_seeded_and_resumes_exactly(dataset, tmp_path):
    cfg = TrainConfig(epochs=2, batch_size=16, seed=3, threads=1)
    straight = train(dataset, "small", tmp_path / "a.safetensors", cfg=cfg)
    once = TrainConfig(epochs=2, batch_size=16, seed=3, threads=1)
    with pytest.raises(_Stop):  # interrupted after its first epoch's checkpoint
        train(dataset, "small", tmp_path / "b.safetensors", cfg=once, on_epoch=lambda e, r: _stop_after_first(e))
    resumed = train(dataset, "small", tmp_path / "b.safetensors", cfg=once, resume=True)
    assert resumed["l2_avg_m"] == pytest.approx(straight["l2_avg_m"], rel=1e-6)
    a, _ = load_checkpoint(tmp_path / "a.safetensors")
    b, info = load_checkpoint(tmp_path / "b.safetensors")
    assert all(torch.allclose(x, y, atol=1e-6) for x, y in zip(a.state_dict().values(), b.state_dict().values()))
    assert [h["epoch"] for h in info["history"]] == [1, 2] and "map_miou" in info["history"][-1]


class _Stop(Exception):
    pass


def _stop_after_first(epoch):
    if epoch == 1:
        raise _Stop


def test_grid_mismatch_is_a_one_line_error(dataset, tmp_path, monkeypatch):
    import dataclasses

    from policies.map import train as train_mod

    original = train_mod.get_config
    monkeypatch.setattr(train_mod, "get_config", lambda n, f: dataclasses.replace(original(n, f), bev_channels=7))
    with pytest.raises(ValueError, match="meta.json: grid 200 px with 5 channels, config 'small' expects 200 px with 7"):
        train(dataset, "small", tmp_path / "c.safetensors", cfg=TrainConfig(epochs=1, threads=1))


def test_dagger_collection_labels_the_drivers_states_with_expert_plans(tmp_path):
    meta = collect("intersection-v1", 1, 2, tmp_path / "dagger", driver="constant-velocity")  # seed 2 turns right
    assert meta["driver"] == "constant-velocity" and "expert plan" in meta["labels"]
    b = SampleSet.open(tmp_path / "dagger").batch(np.arange(len(SampleSet.open(tmp_path / "dagger"))))
    assert b["future_valid"].all()
    # Constant velocity drives straight on, yet the expert's labels turn right at the junction.
    assert (b["future_xy"][:, -1, 1] < -2.0).any()

    # Another labeller labels the very same states: the driver never sees the labels.
    meta = collect("intersection-v1", 1, 2, tmp_path / "committed", driver="constant-velocity", labeller="expert-commit")
    assert meta["labels"] == "expert-commit plan at the driver's states"
    c = SampleSet.open(tmp_path / "committed").batch(np.arange(len(b["ego_status"])))
    assert np.array_equal(c["ego_status"], b["ego_status"]) and np.array_equal(c["bev"], b["bev"])


def test_fine_tuning_starts_from_the_given_weights(dataset, tmp_path):
    base = tmp_path / "base.safetensors"
    train(dataset, "small", base, cfg=TrainConfig(epochs=1, batch_size=16, seed=1, threads=1))
    tuned = tmp_path / "tuned.safetensors"
    # A vanishing learning rate leaves the initial weights in place: the run started from them.
    train(dataset, "small", tuned, cfg=TrainConfig(epochs=1, batch_size=16, lr=1e-9, seed=2, threads=1), init_from=base)
    a, _ = load_checkpoint(base)
    b, info = load_checkpoint(tuned)
    assert info["init_from"] == str(base)
    assert all(torch.allclose(x, y, atol=1e-5) for x, y in zip(a.state_dict().values(), b.state_dict().values()))
    with pytest.raises(ValueError, match="base.safetensors: trained with another config"):
        train(dataset, "small", tmp_path / "x.safetensors", fusion="no_pom", cfg=TrainConfig(epochs=1, threads=1), init_from=base)


def test_a_signals_channel_dataset_trains_a_model_that_asks_for_it(tmp_path):
    from map_sim.backends.sumo import SumoBackend
    from map_sim.observe.builder import ObservationBuilder, ObservationConfig
    from map_sim.rollout import RunConfig
    from map_sim.scenarios import get_scenario
    from policies.map.policy import MapPolicy

    root = tmp_path / "sumo"
    config = RunConfig(time_limit_s=5.0, observation=ObservationConfig(signals=True))
    collect("sumo-intersection-v1", 2, 8, root, config=config)  # seed 8 trains, seed 9 validates
    meta = json.loads((root / "meta.json").read_text())
    assert meta["channels"][-1] == "signals"
    everything = SampleSet.open(root)
    b = everything.batch(np.arange(len(everything)))
    assert b["bev"].shape[1:] == (6, 200, 200) and b["bev"][:, 5].any()  # red or amber bars were seen
    out = tmp_path / "m.safetensors"
    train(root, "small", out, cfg=TrainConfig(epochs=1, batch_size=8, threads=1))
    model, _ = load_checkpoint(out)
    assert model.cfg.bev_channels == 6
    backend = SumoBackend()
    try:
        ctx, world = backend.reset(get_scenario("sumo-intersection-v1"), 8, 10)
    finally:
        backend.close()
    builder = ObservationBuilder()  # no signals channel
    builder.reset(ctx)
    with pytest.raises(ValueError, match="needs --bev-signals"):
        MapPolicy(checkpoint=out).act(builder.build([world]))


def test_the_train_command_prints_the_occupancy_iou_of_the_collision_aware_head(dataset, tmp_path):
    from tests.cli_runner import invoke

    r = invoke("train", "--data", dataset, "--out", tmp_path / "o.safetensors", "--epochs", "1", "--fusion", "occ",
               "--batch-size", "16", "--threads", "1")
    assert r.exit_code == 0, r.stderr
    line = " ".join(r.stdout.split())
    assert "occupancy IoU" in line and "(0.5 s " in line and ", 5 s " in line
    r = invoke("train", "--data", dataset, "--out", tmp_path / "m.safetensors", "--epochs", "1", "--batch-size", "16",
               "--threads", "1")
    assert r.exit_code == 0 and "occupancy" not in r.stdout


def test_the_collision_loss_choice_is_the_checkpoints_objective(dataset, tmp_path):
    out = tmp_path / "u.safetensors"
    train(dataset, "small", out, cfg=TrainConfig(epochs=1, batch_size=16, threads=1, collision_loss="univ2x"))
    model, info = load_checkpoint(out)
    assert (model.cfg.loss.collision_terms, model.cfg.loss.collision) == ("univ2x", 1.0)
    assert info["train_config"]["collision_loss"] == "univ2x"
    with pytest.raises(ValueError, match="resume with the same --config/--fusion/--collision-loss/--gaussian-nll"):
        train(dataset, "small", out, cfg=TrainConfig(epochs=2, batch_size=16, threads=1), resume=True)
    with pytest.raises(ValueError, match="--collision-loss: 'uniad' is not one of single, univ2x"):
        train(dataset, "small", tmp_path / "x.safetensors", cfg=TrainConfig(collision_loss="uniad"))


def test_the_collision_aware_head_trains_reports_its_occupancy_and_drives(dataset, tmp_path):
    from map_sim.rollout import RunConfig, run_episode
    from map_sim.scenarios import get_scenario
    from policies.map.policy import MapOccPolicy

    out = tmp_path / "occ.safetensors"
    final = train(dataset, "small", out, fusion="occ", cfg=TrainConfig(epochs=1, batch_size=16, threads=1))
    assert 0.0 <= final["occupancy_iou"] <= 1.0 and np.isfinite(final["l2_avg_m"])
    steps = [x for x in final["occupancy_iou_per_step"] if x is not None]
    assert len(final["occupancy_iou_per_step"]) == 10 and min(steps) - 1e-4 <= final["occupancy_iou"] <= max(steps) + 1e-4
    log = run_episode(get_scenario("intersection-v1"), MapOccPolicy(checkpoint=out), 8, RunConfig(time_limit_s=2.0))
    calls = [f.plan_call for f in log.frames if f.plan_call is not None]
    assert calls and not any(c.invalid for c in calls) and all(0.0 <= c.plan.info["alpha"] <= 1.0 for c in calls)
    shipped = MapOccPolicy()  # its chain's round 8, shipped
    assert shipped.checkpoint.name == "map-occ-small-intersection.safetensors" and shipped.model.cfg.fusion == "occ"
    with pytest.raises(ValueError, match="trained with fusion 'occ', not 'adaptive'"):
        from policies.map.policy import MapPolicy

        MapPolicy(checkpoint=out)


def test_a_run_without_the_road_channels_and_with_line_targets_is_recorded_in_its_checkpoint(dataset, tmp_path):
    out = tmp_path / "blind.safetensors"
    cfg = TrainConfig(epochs=1, batch_size=16, threads=1, mask_targets="lines", drop_channels="road_surface,lane_markings")
    final = train(dataset, "small", out, cfg=cfg)
    model, info = load_checkpoint(out)
    assert model.cfg.dropped_channels == "3,4" and model.cfg.loss.mask_targets == "lines"
    assert info["train_config"]["drop_channels"] == "road_surface,lane_markings" and len(final["map_iou"]) == 4
    with pytest.raises(ValueError, match="--drop-channels: 'road' is not a channel of .*agents@-0.0s"):
        train(dataset, "small", tmp_path / "x.safetensors", cfg=TrainConfig(epochs=1, threads=1, drop_channels="road"))
    with pytest.raises(ValueError, match="--mask-targets: 'thick' is not one of area, lines"):
        train(dataset, "small", tmp_path / "x.safetensors", cfg=TrainConfig(epochs=1, threads=1, mask_targets="thick"))


def test_a_mean_head_is_trained_with_speed_dropout_and_noise_recorded_and_refuses_an_nll_weight(dataset, tmp_path):
    out = tmp_path / "mean.safetensors"
    cfg = TrainConfig(epochs=1, batch_size=16, threads=1, plan_head="mean", speed_dropout=0.5, speed_noise=1.0)
    final = train(dataset, "small", out, cfg=cfg)
    model, info = load_checkpoint(out)
    assert model.cfg.plan_head == "mean" and info["train_config"]["plan_head"] == "mean" and final["l2_avg_m"] > 0
    assert info["train_config"]["speed_dropout"] == 0.5  # a training option, not the model's: kept with its run
    assert info["train_config"]["speed_noise"] == 1.0
    from map_sim.dataset import SampleSet
    from policies.map.train import epoch_pool, start_samples

    data = SampleSet.open(dataset, "train")
    starts = start_samples(data.field("ego_status")[:, 0], data.field("future_xy"), data.field("future_valid"), 1.0)
    pool = epoch_pool(data, TrainConfig(oversample_starts=3))
    assert starts.any() and np.bincount(pool, minlength=len(data)).tolist() == (1 + 2 * starts).tolist()
    assert (epoch_pool(data, TrainConfig()) == np.arange(len(data))).all()
    with pytest.raises(ValueError, match="--oversample-starts: must be >= 1, got 0"):
        train(dataset, "small", tmp_path / "x.safetensors", cfg=TrainConfig(epochs=1, threads=1, oversample_starts=0))
    with pytest.raises(ValueError, match="--gaussian-nll: the 'mean' plan head has no σ and ρ to supervise"):
        train(dataset, "small", tmp_path / "x.safetensors", cfg=TrainConfig(epochs=1, threads=1, plan_head="mean", gaussian_nll=0.1))
    with pytest.raises(ValueError, match="--plan-head: 'mode' is not one of gaussian, mean"):
        train(dataset, "small", tmp_path / "x.safetensors", cfg=TrainConfig(epochs=1, threads=1, plan_head="mode"))

