"""Suite definitions: replay families and what a suite refuses."""

import dataclasses

import pytest

from map_sim.study.runner import open_families
from map_sim.study.suites import QUICK, SUITES, replayed_family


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
    assert V2X_SHIPPED.shipped_weights and V2X_SHIPPED.cooperative_heads == ("map-v2x-bev", "map-v2x-boxes")
    assert all(sweep.v2x for sweep in V2X_SHIPPED.sweeps)  # the link's sweep, on the files that ship
