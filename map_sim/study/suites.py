"""The study's suites: which heads are trained by which recipe and seeds, and which policies
are scored on which families, closed loop and open loop (``map-sim study``)."""

from __future__ import annotations

from dataclasses import dataclass, replace

from map_sim.study.recipe import DAGGER_8_CONSOLIDATED, DAGGER_8_NLL_CONSOLIDATED, NLL_ROUND0, PAPER_ROUND0, TINY, Recipe


@dataclass(frozen=True)
class Head:
    """A learned head: the registered policy that loads its weights and drives its DAgger
    rounds, the trainer's fusion for it, ``recipe``, the recipe it is always trained by where
    that is not the suite's (a model config whose cost needs its own budget), and ``v2x``, the
    payload a cooperative head receives from the roadside units and fuses into its input."""

    policy: str
    fusion: str
    recipe: Recipe | None = None
    v2x: str = "none"


HEADS = {
    h.policy: h
    for h in (
        Head("map", "adaptive"),
        Head("map-no-pom", "no_pom"),
        Head("map-no-ep", "no_ep"),
        Head("univ2x-head", "univ2x"),
        Head("ad-mlp", "ego_mlp"),
        Head("map-occ", "occ"),
        Head("map-paper", "adaptive", PAPER_ROUND0),
        Head("map-v2x-bev", "adaptive", v2x="bev"),
        Head("map-v2x-boxes", "adaptive", v2x="boxes"),
        Head("map-v2x-map", "adaptive", v2x="map"),
        Head("univ2x-head-v2x-bev", "univ2x", v2x="bev"),
        Head("univ2x-head-v2x-boxes", "univ2x", v2x="boxes"),
    )
}


def twin_of(head: str) -> str | None:
    """A cooperative head's no-fusion twin: the head of the same fusion and recipe that gets no
    link (``map`` for ``map-v2x-bev``); None for a head that is not cooperative."""
    h = HEADS[head]
    if h.v2x == "none":
        return None
    return next(name for name, other in HEADS.items() if (other.fusion, other.recipe, other.v2x) == (h.fusion, h.recipe, "none"))


@dataclass(frozen=True)
class Sweep:
    """One observation knob swept over ``levels``: ``key`` a run-config field as ``map-sim
    bench --set`` names it, each level its value as text; the first level is the unperturbed
    one. Knobs of the ego status also apply to open-loop scoring (the replays' CAN bus);
    perception knobs do not (open loop sees ground-truth perception)."""

    name: str
    key: str
    levels: tuple[str, ...]
    fixed: tuple[str, ...] = ()  # KEY=VALUE overrides set at every level (a bursty-loss sweep's burst length)

    @property
    def open_loop(self) -> bool:
        return self.key.startswith("observation.ego_status.")

    @property
    def v2x(self) -> bool:
        """A knob of the V2X link: swept for the cooperative heads only, each over its own payload."""
        return self.key.startswith("observation.v2x.")

    def overrides(self, level: str) -> list[str]:
        return [*self.fixed, f"{self.key}={level}"]

    def unperturbed(self, level: str) -> bool:
        """Whether ``level`` leaves the run config at its default: that level is the same run
        in every sweep, so the study drives it once for all of them."""
        from map_sim.config_overrides import apply_overrides
        from map_sim.rollout import RunConfig

        return apply_overrides(RunConfig(), self.overrides(level)) == RunConfig()

    def run_name(self, level: str) -> str:
        """The run ``level`` is, by name: ``<sweep>/<level>``, or ``unperturbed`` for the level
        every sweep starting from the default config shares (driven once, counted once)."""
        return "unperturbed" if self.unperturbed(level) else f"{self.name}/{level}"


# Ego-status robustness (issue 17, item 3): noise, a wheel-speed bias and dropped CAN frames,
# each at none, a moderate and a severe level (three levels each keep the full study's
# evaluation within its two hours; the unperturbed level is driven once for all sweeps).
EGO_SWEEPS = (
    Sweep("speed-noise", "observation.ego_status.speed_noise", ("0", "1", "2")),
    Sweep("speed-bias", "observation.ego_status.speed_bias", ("0", "2", "4")),
    Sweep("can-drop", "observation.ego_status.drop", ("0", "0.5", "0.75")),
)
# Map-perception sensitivity: blocks of road cells lost (0.05, the default, upwards).
MAP_SWEEPS = (Sweep("road-dropout", "observation.perception.dropout", ("0.05", "0.3", "0.6")),)
# The V2X link (issue 18): latency, independent and bursty loss, and a bandwidth cap, from the
# ideal link the cooperative heads were trained over. A unit's BEV is 25,016 B a frame (250 kB/s
# at 10 Hz), its boxes ~0.2-1 kB a frame.
V2X_SWEEPS = (
    Sweep("v2x-latency", "observation.v2x.channel.latency_ms", ("0", "200", "500")),
    Sweep("v2x-loss", "observation.v2x.channel.loss", ("0", "0.25", "0.5")),
    Sweep("v2x-bursty-loss", "observation.v2x.channel.loss", ("0", "0.25", "0.5"), ("observation.v2x.channel.burst=5",)),
    Sweep("v2x-bandwidth", "observation.v2x.channel.bandwidth_bps", ("none", "100000", "5000")),
)


REPLAY_SCENARIO = "spd-replay-v1"
POOLED = "pooled"  # in place of a training seed: a head's seeds that shared the episodes, as one run
OPEN_LOOP_BASELINES = ("constant-velocity",)


def replayed_family(family: str) -> str | None:
    """The family whose exported test episodes ``family`` replays closed loop, for a replay
    family ``spd-replay-v1@<family>``; None for a family that is a scenario of its own."""
    scenario, at, source = family.partition("@")
    return source if at and scenario == REPLAY_SCENARIO else None


@dataclass(frozen=True)
class Suite:
    """``heads`` are each trained by ``recipe`` on ``train_scenario``'s train split once per
    training seed; then every head's checkpoints and every baseline drive ``episodes`` test
    episodes of each family in ``families`` (closed loop), and are scored open loop on
    ``openloop_episodes`` expert test episodes of each family exported as SPD replays. A
    family ``spd-replay-v1@F`` drives those exported episodes of F closed loop again, as
    replays (``map-sim bench --scenario spd-replay --spd``): the same scenes as F's open loop,
    so the two rankings compare on identical inputs. Each
    of ``sweeps`` runs the heads and baselines but the expert (whose plans read the ground
    truth) on ``sweep_episodes`` test episodes of ``sweep_family`` at each of its levels,
    closed loop and, for ego-status knobs, open loop.

    With ``share_episodes`` a head's training seeds split each family's ``episodes`` test
    episodes between them (seed k of S drives episodes k, k + S, …), so a head's cell holds
    ``episodes`` distinct episodes at the cost of one seed's; otherwise every seed drives all
    of them. ``sweep_seeds`` are the training seeds the sweeps run (None: all of them) and
    ``sweep_heads`` the heads the sweeps of ego status and map perception run (None: all; the
    V2X sweeps run every cooperative head). A
    cooperative head drives only the families whose scenario declares roadside units (on any
    other it would be its no-fusion twin with nothing to hear).

    With ``shipped_weights`` nothing is trained: each head drives the weights it ships
    (``policies/map/checkpoints``, made by ``recipe``; the model card says how), as its one
    training seed 0, so its rows have no spread across seeds. With ``trains_with`` the suite's
    chains are those of the suite so named (by the same recipe, scenario and seeds), in its
    training directory beside this suite's results root, so a head the two share is trained
    once (``runner.train_dir``)."""

    name: str
    train_scenario: str
    families: tuple[str, ...]
    heads: tuple[str, ...]
    baselines: tuple[str, ...]
    training_seeds: tuple[int, ...]
    recipe: Recipe
    episodes: int
    openloop_episodes: int
    sweeps: tuple[Sweep, ...] = ()
    sweep_family: str = ""
    sweep_episodes: int = 0
    share_episodes: bool = False
    sweep_seeds: tuple[int, ...] | None = None
    sweep_heads: tuple[str, ...] | None = None
    shipped_weights: bool = False
    trains_with: str = ""
    note: str = ""

    @property
    def cooperative_heads(self) -> tuple[str, ...]:
        return tuple(h for h in self.heads if HEADS[h].v2x != "none")

    def recipe_of(self, head: str) -> Recipe:
        """The recipe ``head`` is trained by here: its own, else the suite's."""
        return HEADS[head].recipe or self.recipe

    def __post_init__(self) -> None:
        unknown = [h for h in self.heads if h not in HEADS]
        if unknown:
            raise ValueError(f"suite {self.name}: unknown heads {unknown}; known: {', '.join(HEADS)}")
        for family in self.families:
            source = replayed_family(family)
            if source is not None and (source not in self.families or replayed_family(source) is not None):
                raise ValueError(f"suite {self.name}: {family} replays {source}, which must be one of its other families")
        if any(sweep.v2x for sweep in self.sweeps) and not self.cooperative_heads:
            raise ValueError(f"suite {self.name}: a V2X sweep needs a cooperative head (one with a v2x payload)")
        if self.sweeps and (self.sweep_family not in self.families or self.sweep_episodes < 1):
            raise ValueError(f"suite {self.name}: sweeps need a sweep_family among {self.families} and sweep_episodes >= 1")
        if self.share_episodes and self.episodes < len(self.training_seeds):
            raise ValueError(f"suite {self.name}: {self.episodes} episodes cannot be shared by {len(self.training_seeds)} training seeds")
        if self.sweep_seeds is not None and not set(self.sweep_seeds) <= set(self.training_seeds):
            raise ValueError(f"suite {self.name}: sweep_seeds {self.sweep_seeds} must be among the training seeds {self.training_seeds}")
        if self.shipped_weights and self.training_seeds != (0,):
            raise ValueError(f"suite {self.name}: shipped weights are one training seed each: training_seeds must be (0,)")
        if self.trains_with and self.shipped_weights:
            raise ValueError(f"suite {self.name}: a suite of shipped weights trains nothing, with {self.trains_with} or alone")
        if self.sweep_heads is not None and not set(self.sweep_heads) <= set(self.heads):
            raise ValueError(f"suite {self.name}: sweep_heads {self.sweep_heads} must be among the heads {self.heads}")

    def rows(self) -> list[tuple[str, int | None]]:
        """(policy, training seed; None for a baseline) of every row the study scores."""
        return [(b, None) for b in self.baselines] + [(h, seed) for h in self.heads for seed in self.training_seeds]

    def drives(self, family: str, policy: str) -> bool:
        """Whether ``policy`` has a row on ``family``: all do but a cooperative head where no
        roadside unit is there to hear (the family's scenario declares none, or, for a replay
        family, the family it replays does not: the export writes that one's)."""
        from map_sim.scenarios import get_scenario

        return policy not in self.cooperative_heads or get_scenario(replayed_family(family) or family).roadside is not None

    def scored_open_loop(self, policy: str, seed: int | None) -> bool:
        """Whether a row is scored open loop: every head and constant velocity (the expert's
        export is its own open-loop answer, L2 0)."""
        return seed is not None or policy in OPEN_LOOP_BASELINES

    def swept(self, sweep: Sweep, policy: str, seed: int | None) -> bool:
        """Whether ``sweep`` runs a row: all but the expert (whose plans read the ground truth),
        of the ``sweep_seeds``; for a knob of the V2X link only the cooperative heads (the
        others never read the link), for any other knob the baselines and ``sweep_heads``."""
        if policy == "expert" or not (seed is None or self.sweep_seeds is None or seed in self.sweep_seeds):
            return False
        if sweep.v2x:
            return policy in self.cooperative_heads
        return seed is None or self.sweep_heads is None or policy in self.sweep_heads

    def share_of(self, seed: int | None) -> tuple[int, int]:
        """The (k, n) share of each family's test episodes a row of training ``seed`` drives
        (``bench.BenchRun.share``); a baseline (seed None) drives them all."""
        if seed is None or not self.share_episodes:
            return (0, 1)
        return (self.training_seeds.index(seed), len(self.training_seeds))


QUICK = Suite(
    "quick",
    train_scenario="intersection-v2",
    families=("intersection-v2", "spd-replay-v1@intersection-v2"),
    heads=("map", "univ2x-head"),
    baselines=("expert", "constant-velocity"),
    training_seeds=(0, 1),
    recipe=TINY,
    episodes=4,
    openloop_episodes=1,
    sweeps=(Sweep("speed-noise", "observation.ego_status.speed_noise", ("0", "2")),
            Sweep("road-dropout", "observation.perception.dropout", ("0.05", "0.5"))),
    sweep_family="intersection-v2",
    sweep_episodes=1,
    note="a smoke-sized run of the whole pipeline (minutes): its numbers mean nothing",
)

# The study of issue 17: the paper's head, its two ablations, the UniV2X-style head, the
# ego-status-only MLP and the collision-aware MAP, three training seeds each of the shipped
# recipe with σ and ρ supervised by a Gaussian NLL (dagger-8-nll-consolidated), on the generated
# intersections and roundabouts, the SUMO junction (a simulator the heads were not trained in,
# without the signals channel they never saw) and the intersections' exported test episodes
# replayed. Sized so that its evaluation runs in under two hours on this machine's two workers
# (``map-sim study --phase plan``): a head's three seeds share each family's 100 test episodes,
# and the sweeps run training seed 0 on 30 episodes. Its training phase is ~90 min per BEV head
# and seed here (2 threads, alone; round 9 adds ~5). The cooperative heads' three seeds are
# their own suite, V2X_FULL, which drives this one's chains of their twins.
FULL = Suite(
    "full",
    train_scenario="intersection-v2",
    families=("intersection-v2", "roundabout-v2", "sumo-intersection-v1", "spd-replay-v1@intersection-v2"),
    # The train phase trains the heads in this order (a chain is ~100 min here), so the paper's
    # comparison (MAP against the UniV2X-style head) and the collision-aware fix have their three
    # seeds first, then the ablations and the baseline MLP.
    heads=("map", "univ2x-head", "map-occ", "map-no-pom", "map-no-ep", "ad-mlp"),
    baselines=("expert", "constant-velocity"),
    training_seeds=(0, 1, 2),
    recipe=DAGGER_8_NLL_CONSOLIDATED,
    episodes=100,
    openloop_episodes=20,
    sweeps=EGO_SWEEPS + MAP_SWEEPS,
    sweep_family="intersection-v2",
    sweep_episodes=30,
    share_episodes=True,
    sweep_seeds=(0,),
)

# The V2X link's sweep on the weights that ship today (issue 18): the cooperative heads that
# ship and their no-fusion twins (the shipped `map` and `univ2x-head`), all made by map's recipe
# (dagger-8-consolidated, one training seed each), closed loop on the generated intersections and
# the SUMO junction, and every V2X knob on 30 test episodes of the intersections. What the full
# study measures across three seeds of its own training, this measures now, on the files a
# researcher gets.
V2X_SHIPPED = Suite(
    "v2x-shipped",
    train_scenario="intersection-v2",
    families=("intersection-v2", "sumo-intersection-v1"),
    heads=("map", "map-v2x-bev", "map-v2x-boxes", "map-v2x-map", "univ2x-head", "univ2x-head-v2x-bev", "univ2x-head-v2x-boxes"),
    baselines=("expert", "constant-velocity"),
    training_seeds=(0,),
    recipe=DAGGER_8_CONSOLIDATED,
    episodes=100,
    openloop_episodes=20,
    sweeps=V2X_SWEEPS,
    sweep_family="intersection-v2",
    sweep_episodes=30,
    shipped_weights=True,
    note="the shipped weights, one training seed per head: no spread across seeds",
)

# The V2X link's sweep across three training seeds of the study's recipe: the cooperative heads
# beside their no-fusion twins, whose chains are the full suite's (trains_with), so `map` and
# `univ2x-head` are trained once for both; families, episodes and sweeps as v2x-shipped's, a
# head's seeds sharing each family's test episodes as in the full suite.
V2X_FULL = replace(
    V2X_SHIPPED, name="v2x-full", shipped_weights=False, note="", training_seeds=FULL.training_seeds, recipe=FULL.recipe,
    share_episodes=True, sweep_seeds=(0,), trains_with=FULL.name,
)

# Issue 17's questions asked now of the weights that ship, for the no-fusion heads made by the
# shipped recipe (dagger-8-consolidated, one training seed each): MAP, the collision-aware MAP
# and the UniV2X-style head, with the expert and constant velocity, on the full study's
# families, and the ego-status and map-perception sweeps on 30 test episodes of the
# intersections. Heads by other recipes (ad-mlp, map-sumo at dagger-8; the ablations' round 0)
# stay out: a report compares heads that went through one recipe.
SHIPPED = Suite(
    "shipped",
    train_scenario="intersection-v2",
    families=FULL.families,
    heads=("map", "map-occ", "univ2x-head"),
    baselines=("expert", "constant-velocity"),
    training_seeds=(0,),
    recipe=DAGGER_8_CONSOLIDATED,
    episodes=100,
    openloop_episodes=20,
    sweeps=EGO_SWEEPS + MAP_SWEEPS,
    sweep_family="intersection-v2",
    sweep_episodes=30,
    shipped_weights=True,
    note="the shipped weights of the no-fusion heads made by the shipped recipe, one training seed each: no spread "
         "across seeds (the three-seed study is --suite full)",
)

# The `paper` config (UniV2X's planner size) as its own row (issue 17's fidelity item): MAP at
# that size and at the small config's, both by round 0 of the study's recipe (nll-round0 and
# paper-round0 differ by the config alone, so the two are paired episode by episode), training
# seed 0, closed loop on the intersections and their exported test episodes replayed, and
# open loop on those. Round 0 only: the paper config trains at ~40x the small one's cost a
# sample here (README, "The paper config's row").
PAPER = Suite(
    "paper",
    train_scenario=FULL.train_scenario,
    families=("intersection-v2", "spd-replay-v1@intersection-v2"),
    heads=("map", "map-paper"),
    baselines=(),
    training_seeds=(0,),
    recipe=NLL_ROUND0,
    episodes=FULL.episodes,
    openloop_episodes=FULL.openloop_episodes,
    note="round 0 of the study's recipe only, one training seed: the paper config against the small one, nothing more",
)

SUITES = {s.name: s for s in (QUICK, FULL, V2X_FULL, V2X_SHIPPED, SHIPPED, PAPER)}
