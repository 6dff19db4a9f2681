"""Training recipes run by ``run_recipe``: which collections and trainings a run asks for, what
a rerun keeps, and what it refuses, with collection and training replaced by recorders."""

import dataclasses
import json

import pytest

from map_sim.study.recipe import COMPLETE, DAGGER_8, DAGGER_8_COMMIT, DAGGER_8_CONSOLIDATED, PIN, RECIPES, Collection, Recipe, Round, run_recipe
from tests.cli_runner import assert_one_line_error, invoke

TWO_ROUNDS = Recipe(
    "two-rounds",
    (
        Round((Collection("expert", 2, 1008),), 1, 1e-3),
        Round((Collection("dagger-1a", 1, 1010), Collection("dagger-1b", 1, 1011)), 2, 3e-4, 3, True),
    ),
)


@pytest.fixture
def recorded(monkeypatch):
    """Collection and training as recorders: ``calls`` lists ("collect", out, driver,
    checkpoint) and ("train", out, data, init_from, epochs, lr, shift) in order."""
    import map_sim.dataset
    import map_sim.registry

    calls = []
    failing = set()

    def collect(scenario, episodes, seed, out, executor, config, on_episode, driver, driver_checkpoint, retries, labeller):
        calls.append(("collect", out.name, driver, driver_checkpoint and driver_checkpoint.name)
                     + (() if labeller == "expert" else (labeller,)))
        out.mkdir(parents=True)
        (out / "meta.json").write_text("{}")
        return {"failed": [{"seed": seed, "reason": "boom"}] if out.name in failing else []}

    def train(data, config, out, *, fusion, resume, on_epoch, init_from, epochs, lr, seed, threads, device, shift_px, plan_head, gaussian_nll):
        calls.append(("train", out.name, [d.name for d in data], init_from and init_from.name, epochs, lr, shift_px)
                     + (() if plan_head == "gaussian" else (plan_head,)) + (() if not gaussian_nll else (f"nll={gaussian_nll}",))
                     + (() if device == "cpu" else (f"device={device}",)))
        out.write_bytes(b"weights")
        return {"epoch": epochs, "elapsed_s": 2.5 * epochs}  # the last epoch's record, as the trainer returns it

    monkeypatch.setattr(map_sim.dataset, "collect", collect)
    real = map_sim.registry.load_entry_point
    monkeypatch.setattr(map_sim.registry, "load_entry_point",
                        lambda group, name: train if group == "map_sim.trainers" else real(group, name))
    return calls, failing


def test_a_run_collects_with_the_previous_round_driving_and_trains_on_everything_so_far(tmp_path, recorded):
    calls, _ = recorded
    last = run_recipe(TWO_ROUNDS, tmp_path, "intersection-v2", "adaptive", "map")
    assert last == tmp_path / "round1.safetensors"
    assert calls == [
        ("collect", "expert", "expert", None),
        ("train", "round0.safetensors", ["expert"], None, 1, 1e-3, 0),
        ("collect", "dagger-1a", "map", "round0.safetensors"),
        ("collect", "dagger-1b", "map", "round0.safetensors"),
        ("train", "round1.safetensors", ["expert", "dagger-1a", "dagger-1b"], "round0.safetensors", 2, 3e-4, 3),
    ]
    assert all((tmp_path / "data" / n / COMPLETE).exists() for n in ("expert", "dagger-1a", "dagger-1b"))
    # each round's marker keeps its training time, which the study's report sums
    assert [json.loads((tmp_path / f"round{k}.safetensors.{COMPLETE}").read_text())["train_s"] for k in (0, 1)] == [2.5, 5.0]


def test_a_rerun_keeps_finished_collections_and_collects_an_unfinished_one_again(tmp_path, recorded):
    calls, _ = recorded
    run_recipe(TWO_ROUNDS, tmp_path, "intersection-v2", "adaptive", "map")
    (tmp_path / "data" / "dagger-1b" / COMPLETE).unlink()  # as if stopped while collecting
    (tmp_path / "data" / "dagger-1b" / "partial.npz").write_text("")
    (tmp_path / "round1.safetensors").unlink()  # so round 1 is still to train
    (tmp_path / "round1.safetensors.COMPLETE").unlink()
    calls.clear()
    run_recipe(TWO_ROUNDS, tmp_path, "intersection-v2", "adaptive", "map")
    assert [c[:2] for c in calls] == [("collect", "dagger-1b"), ("train", "round1.safetensors")]  # round 0 kept
    assert not (tmp_path / "data" / "dagger-1b" / "partial.npz").exists()


def test_an_unfinished_training_is_resumed_and_a_finished_round_survives_losing_its_data(tmp_path, recorded):
    import shutil

    calls, _ = recorded
    run_recipe(TWO_ROUNDS, tmp_path, "intersection-v2", "adaptive", "map")
    (tmp_path / "round1.safetensors.COMPLETE").unlink()  # as if stopped while training round 1
    shutil.rmtree(tmp_path / "data")  # and the data lost: only the checkpoints and markers kept
    calls.clear()
    run_recipe(TWO_ROUNDS, tmp_path, "intersection-v2", "adaptive", "map")
    assert [c[:2] for c in calls] == [("collect", "expert"), ("collect", "dagger-1a"), ("collect", "dagger-1b"),
                                      ("train", "round1.safetensors")]  # round 0 not retrained; round 1 resumed
    assert calls[1][3] == "round0.safetensors"  # the kept round 0 drives again


def test_a_finished_chain_without_its_data_is_kept_without_collecting(tmp_path, recorded):
    import shutil

    calls, _ = recorded
    run_recipe(TWO_ROUNDS, tmp_path, "intersection-v2", "adaptive", "map")
    shutil.rmtree(tmp_path / "data")
    (tmp_path / "round0.safetensors").unlink()  # only the last round kept, as chains/ keeps it
    calls.clear()
    events = []
    assert run_recipe(TWO_ROUNDS, tmp_path, "intersection-v2", "adaptive", "map", on_event=events.append) == tmp_path / "round1.safetensors"
    assert calls == [] and [(e.kind, e.round) for e in events] == [("kept", 1)]
    with pytest.raises(ValueError):  # the pin is still checked first
        run_recipe(TWO_ROUNDS, tmp_path, "intersection-v2", "adaptive", "map-occ")


def test_round_0_data_can_live_in_a_shared_directory(tmp_path, recorded):
    calls, _ = recorded
    run_recipe(TWO_ROUNDS, tmp_path / "a", "intersection-v2", "adaptive", "map", shared_data=tmp_path / "expert")
    run_recipe(TWO_ROUNDS, tmp_path / "b", "intersection-v2", "univ2x", "univ2x-head", shared_data=tmp_path / "expert")
    assert [c[1] for c in calls if c[0] == "collect"] == ["expert", "dagger-1a", "dagger-1b", "dagger-1a", "dagger-1b"]
    assert (tmp_path / "expert" / "expert" / COMPLETE).exists() and not (tmp_path / "a" / "data" / "expert").exists()


def test_a_failed_episode_stops_the_run_unmarked_naming_the_seed(tmp_path, recorded):
    calls, failing = recorded
    failing.add("dagger-1a")
    with pytest.raises(RuntimeError, match=r"dagger-1a: 1 episode\(s\) failed, e.g. seed 1010: boom"):
        run_recipe(TWO_ROUNDS, tmp_path, "intersection-v2", "adaptive", "map")
    assert not (tmp_path / "data" / "dagger-1a" / COMPLETE).exists()
    assert calls[-1][:2] == ("collect", "dagger-1a")


def test_a_directory_made_by_another_run_is_refused_naming_what_differs(tmp_path, recorded):
    run_recipe(TWO_ROUNDS, tmp_path, "intersection-v2", "adaptive", "map")
    assert json.loads((tmp_path / PIN).read_text())["recipe"]["name"] == "two-rounds"
    with pytest.raises(ValueError, match=r"recipe\.json: this directory was trained with other bev_signals, seed;"):
        run_recipe(TWO_ROUNDS, tmp_path, "intersection-v2", "adaptive", "map", seed=1, bev_signals=True)


def test_a_finished_round_whose_checkpoint_was_replaced_is_refused_naming_it(tmp_path, recorded):
    """A round's marker records the hash of the file it finished with; a chain resumed on
    another file in its place would carry a round it never trained. A marker from before the
    hash was kept (empty) is trusted as before."""
    import hashlib

    calls, _ = recorded
    run_recipe(TWO_ROUNDS, tmp_path, "intersection-v2", "adaptive", "map")
    marker = json.loads((tmp_path / f"round1.safetensors.{COMPLETE}").read_text())
    assert marker["sha256"] == hashlib.sha256(b"weights").hexdigest() and marker["train_s"] == 5.0
    (tmp_path / "round1.safetensors").write_bytes(b"another chain's weights")
    with pytest.raises(ValueError, match=r"round1\.safetensors: not the checkpoint its round finished with .*put that round's file back"):
        run_recipe(TWO_ROUNDS, tmp_path, "intersection-v2", "adaptive", "map")
    (tmp_path / f"round1.safetensors.{COMPLETE}").write_text("")  # as markers were written before
    calls.clear()
    run_recipe(TWO_ROUNDS, tmp_path, "intersection-v2", "adaptive", "map")
    assert calls == []


def test_a_recipe_that_adds_rounds_takes_a_chain_on_and_trains_only_its_new_rounds(tmp_path, recorded):
    """A finished two-rounds chain carried on by a recipe that appends a round collecting
    nothing: rounds 0 and 1 are kept, the new one trains on its window, the pin is the new
    recipe's; the shorter recipe or one whose first rounds differ is then refused."""
    import dataclasses

    calls, _ = recorded
    run_recipe(TWO_ROUNDS, tmp_path, "intersection-v2", "adaptive", "map")
    calls.clear()
    longer = Recipe("two-rounds-and-one", (*TWO_ROUNDS.rounds, Round((), 1, 3e-4, 3, True, ("expert", "dagger-1b"))))
    assert run_recipe(longer, tmp_path, "intersection-v2", "adaptive", "map").name == "round2.safetensors"
    assert calls == [("train", "round2.safetensors", ["expert", "dagger-1b"], "round1.safetensors", 1, 3e-4, 3)]
    assert json.loads((tmp_path / PIN).read_text())["recipe"]["name"] == "two-rounds-and-one"
    with pytest.raises(ValueError, match="trained with other recipe"):
        run_recipe(TWO_ROUNDS, tmp_path, "intersection-v2", "adaptive", "map")
    changed = Recipe("changed", (dataclasses.replace(longer.rounds[0], epochs=2), *longer.rounds[1:], longer.rounds[-1]))
    with pytest.raises(ValueError, match="trained with other recipe"):
        run_recipe(changed, tmp_path, "intersection-v2", "adaptive", "map")
    with pytest.raises(ValueError, match="trained with other recipe, seed;"):
        run_recipe(Recipe("more", (*longer.rounds, longer.rounds[-1])), tmp_path, "intersection-v2", "adaptive", "map", seed=1)


def test_a_mean_head_recipe_trains_every_round_so_and_is_pinned_as_such(tmp_path, recorded):
    import dataclasses

    calls, _ = recorded
    run_recipe(TWO_ROUNDS, tmp_path / "gaussian", "intersection-v2", "adaptive", "map")
    assert "plan_head" not in json.loads((tmp_path / "gaussian" / PIN).read_text())["recipe"]  # as pins before the field
    calls.clear()
    mean = dataclasses.replace(TWO_ROUNDS, plan_head="mean")
    run_recipe(mean, tmp_path / "mean", "intersection-v2", "adaptive", "map")
    assert [c[-1] for c in calls if c[0] == "train"] == ["mean", "mean"]
    assert json.loads((tmp_path / "mean" / PIN).read_text())["recipe"]["plan_head"] == "mean"
    with pytest.raises(ValueError, match="trained with other recipe"):
        run_recipe(mean, tmp_path / "gaussian", "intersection-v2", "adaptive", "map")


def test_a_gaussian_nll_recipe_supervises_sigma_and_rho_in_every_round_and_is_pinned_as_such(tmp_path, recorded):
    import dataclasses

    calls, _ = recorded
    run_recipe(TWO_ROUNDS, tmp_path / "unsupervised", "intersection-v2", "adaptive", "map")
    assert "gaussian_nll" not in json.loads((tmp_path / "unsupervised" / PIN).read_text())["recipe"]  # as pins before the field
    calls.clear()
    nll = dataclasses.replace(TWO_ROUNDS, gaussian_nll=0.1)
    run_recipe(nll, tmp_path / "nll", "intersection-v2", "adaptive", "map")
    assert [c[-1] for c in calls if c[0] == "train"] == ["nll=0.1", "nll=0.1"]
    assert json.loads((tmp_path / "nll" / PIN).read_text())["recipe"]["gaussian_nll"] == 0.1
    with pytest.raises(ValueError, match="trained with other recipe"):
        run_recipe(nll, tmp_path / "unsupervised", "intersection-v2", "adaptive", "map")
    with pytest.raises(ValueError, match="recipe both: plan head 'mean' has no σ and ρ for a Gaussian NLL term"):
        Recipe("both", TWO_ROUNDS.rounds, plan_head="mean", gaussian_nll=0.1)
    assert RECIPES["dagger-8-nll-consolidated"] == dataclasses.replace(DAGGER_8_CONSOLIDATED, name="dagger-8-nll-consolidated",
                                                                       gaussian_nll=0.1)


def test_a_committing_labeller_labels_the_dagger_rounds_and_is_pinned(tmp_path, recorded):
    import dataclasses

    calls, _ = recorded
    committed = dataclasses.replace(TWO_ROUNDS, labeller="expert-commit")
    run_recipe(committed, tmp_path, "intersection-v2", "adaptive", "map")
    collects = [c for c in calls if c[0] == "collect"]
    assert collects[0] == ("collect", "expert", "expert", None)  # round 0: the expert drives, nothing to label
    assert collects[1:] == [("collect", "dagger-1a", "map", "round0.safetensors", "expert-commit"),
                            ("collect", "dagger-1b", "map", "round0.safetensors", "expert-commit")]
    assert json.loads((tmp_path / PIN).read_text())["recipe"]["labeller"] == "expert-commit"
    assert DAGGER_8_COMMIT.rounds == DAGGER_8.rounds and DAGGER_8_COMMIT.labeller == "expert-commit"


def test_a_consolidating_round_collects_nothing_and_fine_tunes_on_its_window(tmp_path, recorded):
    calls, _ = recorded
    window = Recipe("window", (*TWO_ROUNDS.rounds, Round((), 1, 1e-4, 2, True, ("expert", "dagger-1b"))))
    run_recipe(window, tmp_path, "intersection-v2", "adaptive", "map")
    assert [c for c in calls if c[0] == "collect"] == [
        ("collect", "expert", "expert", None), ("collect", "dagger-1a", "map", "round0.safetensors"),
        ("collect", "dagger-1b", "map", "round0.safetensors")]  # round 2 collects nothing
    assert calls[-1] == ("train", "round2.safetensors", ["expert", "dagger-1b"], "round1.safetensors", 1, 1e-4, 2)
    pinned = json.loads((tmp_path / PIN).read_text())["recipe"]["rounds"]
    assert "train_on" not in pinned[0] and pinned[2]["train_on"] == ["expert", "dagger-1b"]
    with pytest.raises(ValueError, match=r"round 2 trains on \['dagger-9'\], not collected by then"):
        Recipe("bad", (*TWO_ROUNDS.rounds, Round((), 1, 1e-4, 0, True, ("dagger-9",))))


def test_a_recipe_must_start_from_scratch():
    with pytest.raises(ValueError, match="round 0 must collect and train from scratch"):
        Recipe("bad", (Round((Collection("expert", 1, 0),), 1, 1e-3, fine_tune=True),))
    with pytest.raises(ValueError, match="round 0 must collect and train from scratch"):
        Recipe("bad", (Round((), 1, 1e-3),))


def test_dagger_8_is_the_shipped_recipe():
    """The script's chain, as the model card states it: 200 expert episodes, 8 DAgger rounds of
    120 episodes on consecutive seeds, 8 / 4 / 8 epochs from scratch, then fine-tunes."""
    assert [c.episodes for c in DAGGER_8.collections] == [200, 60, 60] + [120] * 7
    assert [c.seed for c in DAGGER_8.collections] == [1000, 1400, 1460, 1520, 1640, 1760, 1880, 2000, 2120, 2240]
    assert [(r.epochs, r.lr, r.shift_px, r.fine_tune) for r in DAGGER_8.rounds] == [
        (8, 1e-3, 0, False), (4, 1e-3, 0, False), (8, 1e-3, 3, False), (2, 3e-4, 3, True),
        *[(1, 3e-4, 3, True)] * 5,
    ]


def test_the_shipped_heads_of_map_s_recipe_state_its_seeds():
    """``map-sim policies`` tells where each shipped file came from: a DAgger chain on
    intersection-v2 names the episodes dagger-8 collects (expert 1000-1199, DAgger 1400-2359)."""
    import policies.map.policy as shipped

    expert, *dagger = DAGGER_8.collections
    seeds = (f"train seeds {expert.seed}-{expert.seed + expert.episodes - 1} and "
             f"{dagger[0].seed}-{dagger[-1].seed + dagger[-1].episodes - 1} (train maps only)")
    chains = [cls for cls in vars(shipped).values()
              if "DAgger chain, 8 rounds" in str(getattr(cls, "shipped_recipe", "")) and "intersection-v2" in cls.shipped_recipe]
    assert len(chains) >= 5  # map, univ2x-head, ad-mlp, map-occ, map-v2x-bev
    for cls in chains:
        assert seeds in cls.shipped_recipe, (cls.__name__, cls.shipped_recipe)



def test_the_study_trains_every_head_by_the_shipped_recipe_with_sigma_and_rho_supervised():
    import dataclasses

    from map_sim.study.suites import FULL, QUICK

    assert FULL.recipe == dataclasses.replace(DAGGER_8_CONSOLIDATED, name="dagger-8-nll-consolidated", gaussian_nll=0.1)
    assert DAGGER_8_CONSOLIDATED.plan_head == "gaussian" and not DAGGER_8_CONSOLIDATED.gaussian_nll
    for recipe in (QUICK.recipe, FULL.recipe_of("map-paper")):
        assert (recipe.plan_head, recipe.gaussian_nll) == ("gaussian", 0.1)


def test_the_chain_command_runs_a_recipe_and_names_its_checkpoint(tmp_path, recorded, monkeypatch):
    import map_sim.study.recipe

    calls, _ = recorded
    monkeypatch.setitem(map_sim.study.recipe.RECIPES, "two-rounds", TWO_ROUNDS)
    r = invoke("chain", "--recipe", "two-rounds", "--head", "univ2x-head", "--workers", "1", "--out", tmp_path)
    assert r.exit_code == 0, r.stderr
    assert f"checkpoint: {tmp_path / 'round1.safetensors'}" in r.stdout.replace("\n", "")
    assert ("collect", "dagger-1a", "univ2x-head", "round0.safetensors") in calls
    assert json.loads((tmp_path / PIN).read_text())["fusion"] == "univ2x"


def test_the_chain_command_trains_the_shipped_map_s_recipe_by_default(tmp_path, recorded):
    """``map-sim chain --head map`` reproduces the shipped file's recipe: dagger-8's rounds and
    the ninth, which collects nothing and trains on the expert data and the last four collections."""
    from policies.map.policy import MapPolicy

    calls, _ = recorded
    r = invoke("chain", "--head", "map", "--workers", "1", "--out", tmp_path)
    assert r.exit_code == 0, r.stderr
    assert json.loads((tmp_path / PIN).read_text())["recipe"]["name"] == "dagger-8-consolidated"
    assert "(dagger-8-consolidated)" in MapPolicy.shipped_recipe
    assert calls[-1][:4] == ("train", "round9.safetensors", ["expert", "dagger-5", "dagger-6", "dagger-7", "dagger-8"], "round8.safetensors")
    assert sum(c[0] == "collect" for c in calls) == len(DAGGER_8.collections)


def test_the_paper_head_is_trained_by_its_own_recipe_at_the_paper_size(tmp_path, recorded):
    calls, _ = recorded
    r = invoke("chain", "--head", "map-paper", "--workers", "1", "--out", tmp_path)
    assert r.exit_code == 0, r.stderr
    pinned = json.loads((tmp_path / PIN).read_text())["recipe"]
    assert (pinned["name"], pinned["config"]) == ("paper-round0", "paper")
    assert [c[:2] for c in calls] == [("collect", "expert"), ("train", "round0.safetensors")]
    assert calls[1][4:6] == (8, 1e-3)  # map's round 0: 8 epochs at lr 1e-3


@pytest.mark.parametrize(("args", "message"), [
    (("--recipe", "nope"), "--recipe: unknown recipe 'nope'; valid: dagger-8-consolidated, dagger-8, dagger-8-mean, dagger-8-mean-consolidated, dagger-8-nll-consolidated, dagger-8-commit, tiny, nll-round0, paper-round0"),
    (("--head", "nope"), "--head: unknown head 'nope'; valid: map, map-no-pom, map-no-ep, univ2x-head, ad-mlp, map-occ, map-paper, map-v2x-bev, map-v2x-boxes, map-v2x-map, univ2x-head-v2x-bev, univ2x-head-v2x-boxes"),
    (("--scenario", "nope"), "--scenario:"),
    (("--head", "map-paper", "--recipe", "dagger-8"), "--recipe: head map-paper is trained by its own recipe paper-round0, not dagger-8"),
    (("--recipe", "paper-round0"), "--recipe: paper-round0 trains the paper config, which only its own head takes"),
    (("--device", "nope"), "--device: 'nope' is not a torch device (cpu, cuda, cuda:N)"),
    (("--device", "meta"), "--device: meta: only cpu and cuda are supported"),
    (("--device", "cuda:99"), "--device: cuda:99: "),  # no CUDA here, or not 100 devices
])
def test_the_chain_command_refuses_bad_flags_in_one_line(tmp_path, args, message):
    assert_one_line_error(invoke("chain", "--out", tmp_path / "chain", *args), message)
    assert not (tmp_path / "chain").exists()  # refused before anything was written


def test_the_training_device_reaches_every_round_s_trainer(tmp_path, recorded):
    from map_sim.study.runner import train_phase
    from map_sim.study.suites import QUICK

    calls, _ = recorded
    train_phase(dataclasses.replace(QUICK, recipe=TWO_ROUNDS, heads=("map",), training_seeds=(0,)), tmp_path, device="cuda:1")
    trained = [c for c in calls if c[0] == "train"]
    assert len(trained) == 2 and all(c[-1] == "device=cuda:1" for c in trained)


def test_a_cooperative_head_collects_with_its_payload_and_keeps_its_expert_data_to_itself(tmp_path, recorded, monkeypatch):
    import map_sim.dataset

    configs = []
    real = map_sim.dataset.collect
    monkeypatch.setattr(map_sim.dataset, "collect", lambda *a, **k: (configs.append(a[5]), real(*a, **k))[1])
    run_recipe(TWO_ROUNDS, tmp_path / "coop", "intersection-v2", "adaptive", "map-v2x-bev", shared_data=tmp_path / "shared",
               v2x="bev")
    assert {c.observation.v2x.payload for c in configs} == {"bev"}
    assert json.loads((tmp_path / "coop" / PIN).read_text())["v2x"] == "bev"
    assert (tmp_path / "coop" / "data" / "expert").exists() and not (tmp_path / "shared").exists()
    run_recipe(TWO_ROUNDS, tmp_path / "plain", "intersection-v2", "adaptive", "map")
    assert "v2x" not in json.loads((tmp_path / "plain" / PIN).read_text())  # pins made before V2X stay valid
