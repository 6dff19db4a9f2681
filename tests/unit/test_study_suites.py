"""Suite definitions: replay families and what a suite refuses."""

import dataclasses
import json

import pytest

from map_sim.study.runner import open_families
from map_sim.study.suites import QUICK, SUITES, replayed_family
from tests.unit.test_study_recipe import recorded  # noqa: F401 (a fixture)


def test_a_replay_family_names_the_family_whose_exports_it_drives():
    assert replayed_family("spd-replay-v1@intersection-v2") == "intersection-v2"
    assert replayed_family("intersection-v2") is None and replayed_family("sumo-intersection-v1") is None
    assert replayed_family("roundabout-v2@intersection-v2") is None  # only the replay scenario replays
    assert open_families(("intersection-v2", "spd-replay-v1@intersection-v2")) == ("intersection-v2",)


@pytest.mark.parametrize("families", [("spd-replay-v1@roundabout-v2", "intersection-v2"),
                                      ("intersection-v2", "spd-replay-v1@spd-replay-v1@intersection-v2")])
def test_a_replay_family_must_replay_another_family_of_the_suite(families):
    with pytest.raises(ValueError, match="must be one of its other families"):
        dataclasses.replace(QUICK, families=families)


def test_every_suite_family_is_a_registered_scenario():
    from map_sim.scenarios import get_scenario

    for suite in SUITES.values():
        for family in suite.families:
            get_scenario(family.partition("@")[0])  # raises on an unknown scenario


def test_a_shipped_weights_suite_is_one_training_seed_per_head():
    from map_sim.study.suites import V2X_SHIPPED

    with pytest.raises(ValueError, match="training_seeds must be"):
        dataclasses.replace(V2X_SHIPPED, training_seeds=(0, 1))
    assert V2X_SHIPPED.shipped_weights and V2X_SHIPPED.cooperative_heads == ("map-v2x-bev", "map-v2x-boxes", "map-v2x-map", "univ2x-head-v2x-bev", "univ2x-head-v2x-boxes")
    assert all(sweep.v2x for sweep in V2X_SHIPPED.sweeps)  # the link's sweep, on the files that ship


def test_a_shipped_weights_suite_drives_files_made_by_its_own_recipe():
    """A suite that drives the shipped files compares heads only where they went through one
    recipe: each head's file names the suite's recipe (``map-sim policies``), so shipping a head
    by another recipe without taking it out of the suite fails here."""
    from map_sim.policy import GROUP
    from map_sim.registry import load_entry_point

    shipped = [suite for suite in SUITES.values() if suite.shipped_weights]
    assert {suite.name for suite in shipped} == {"v2x-shipped", "shipped"}
    for suite in shipped:
        for head in suite.heads:
            assert f"({suite.recipe.name}" in load_entry_point(GROUP, head).shipped_recipe, (suite.name, head)
    assert SUITES["shipped"].heads == ("map", "map-occ", "univ2x-head") and not SUITES["shipped"].cooperative_heads


def test_a_suite_that_trains_with_another_keeps_its_chains_and_trains_only_its_own_heads(tmp_path, recorded):
    from map_sim.study.runner import train_phase, trained
    from tests.unit.test_study_recipe import TWO_ROUNDS

    calls, _ = recorded
    first = dataclasses.replace(QUICK, name="first", recipe=TWO_ROUNDS, heads=("map",), training_seeds=(0,))
    second = dataclasses.replace(first, name="second", heads=("map", "univ2x-head"), trains_with="first")
    train_phase(first, tmp_path / "first")
    calls.clear()
    done = train_phase(second, tmp_path / "second")
    assert done == trained(second, tmp_path / "second")
    assert done[("map", 0)] == tmp_path / "first" / "train" / "map" / "seed0" / "round1.safetensors"
    assert done[("univ2x-head", 0)].parent == tmp_path / "first" / "train" / "univ2x-head" / "seed0"
    # map was kept, the expert's episodes were not collected again, and nothing went beside the second root
    assert [c[1] for c in calls] == ["round0.safetensors", "dagger-1a", "dagger-1b", "round1.safetensors"]
    assert not (tmp_path / "second" / "train").exists()


def test_a_suite_trains_with_one_of_the_same_recipe_scenario_and_seeds():
    from map_sim.study.suites import V2X_FULL, V2X_SHIPPED

    assert V2X_FULL.trains_with == "full"
    for suite in SUITES.values():
        if suite.trains_with:
            other = SUITES[suite.trains_with]
            assert (suite.recipe, suite.train_scenario, suite.training_seeds) == (other.recipe, other.train_scenario, other.training_seeds)
    with pytest.raises(ValueError, match="trains nothing"):
        dataclasses.replace(V2X_SHIPPED, trains_with="full")


def test_the_paper_config_is_paired_with_the_small_one_trained_by_the_same_round():
    from map_sim.study.recipe import DAGGER_8_NLL_CONSOLIDATED, NLL_ROUND0, PAPER_ROUND0
    from map_sim.study.runner import reference_of
    from map_sim.study.suites import FULL, PAPER

    assert NLL_ROUND0.rounds == DAGGER_8_NLL_CONSOLIDATED.rounds[:1] and NLL_ROUND0.gaussian_nll == DAGGER_8_NLL_CONSOLIDATED.gaussian_nll
    assert PAPER_ROUND0.trains_as(NLL_ROUND0) and (PAPER_ROUND0.config, NLL_ROUND0.config) == ("paper", "small")
    assert not DAGGER_8_NLL_CONSOLIDATED.trains_as(NLL_ROUND0)
    assert PAPER.recipe_of("map-paper") is PAPER_ROUND0 and reference_of(PAPER, "map-paper") == "map"
    # beside map's whole chain the paper config's round 0 is compared with nothing
    assert reference_of(dataclasses.replace(FULL, heads=(*FULL.heads, "map-paper")), "map-paper") is None


def test_the_paper_suite_trains_both_sizes_on_one_collection_of_expert_episodes(tmp_path, recorded):
    from map_sim.study.runner import train_phase
    from map_sim.study.suites import PAPER

    calls, _ = recorded
    done = train_phase(PAPER, tmp_path)
    assert sorted(done) == [("map", 0), ("map-paper", 0)]
    assert [c[:2] for c in calls] == [("collect", "expert"), ("train", "round0.safetensors"), ("train", "round0.safetensors")]
    configs = [json.loads((tmp_path / "train" / head / "seed0" / "recipe.json").read_text())["recipe"]["config"] for head in ("map", "map-paper")]
    assert configs == ["small", "paper"]
