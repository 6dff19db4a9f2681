"""The study's suites: which heads are trained by which recipe and seeds, and which policies
are scored on which families, closed loop and open loop (``map-sim study``)."""

from __future__ import annotations

from dataclasses import dataclass

from map_sim.study.recipe import DAGGER_8, TINY, Recipe


@dataclass(frozen=True)
class Head:
    """A learned head: the registered policy that loads its weights and drives its DAgger
    rounds, and the trainer's fusion for it."""

    policy: str
    fusion: str


HEADS = {
    h.policy: h
    for h in (
        Head("map", "adaptive"),
        Head("map-no-pom", "no_pom"),
        Head("map-no-ep", "no_ep"),
        Head("univ2x-head", "univ2x"),
    )
}


@dataclass(frozen=True)
class Suite:
    """``heads`` are each trained by ``recipe`` on ``train_scenario``'s train split once per
    training seed; then every head's checkpoints and every baseline drive ``episodes`` test
    episodes of each family in ``families`` (closed loop), and are scored open loop on
    ``openloop_episodes`` expert test episodes of each family exported as SPD replays."""

    name: str
    train_scenario: str
    families: tuple[str, ...]
    heads: tuple[str, ...]
    baselines: tuple[str, ...]
    training_seeds: tuple[int, ...]
    recipe: Recipe
    episodes: int
    openloop_episodes: int
    note: str = ""

    def __post_init__(self) -> None:
        unknown = [h for h in self.heads if h not in HEADS]
        if unknown:
            raise ValueError(f"suite {self.name}: unknown heads {unknown}; known: {', '.join(HEADS)}")


QUICK = Suite(
    "quick",
    train_scenario="intersection-v2",
    families=("intersection-v2",),
    heads=("map", "univ2x-head"),
    baselines=("expert", "constant-velocity"),
    training_seeds=(0, 1),
    recipe=TINY,
    episodes=4,
    openloop_episodes=1,
    note="a smoke-sized run of the whole pipeline (minutes): its numbers mean nothing",
)

# The study of issue 17 as far as it is built: the paper's head, its two ablations and the
# UniV2X-style head, three training seeds of the shipped recipe each, on the generated
# intersections and roundabouts. Its training phase is ~85 min per head and seed here.
FULL = Suite(
    "full",
    train_scenario="intersection-v2",
    families=("intersection-v2", "roundabout-v2"),
    heads=("map", "map-no-pom", "map-no-ep", "univ2x-head"),
    baselines=("expert", "constant-velocity"),
    training_seeds=(0, 1, 2),
    recipe=DAGGER_8,
    episodes=100,
    openloop_episodes=20,
)

SUITES = {s.name: s for s in (QUICK, FULL)}
