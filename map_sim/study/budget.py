"""What a suite's evaluation phase costs, counted before anything runs (``map-sim study
--phase plan``): the episodes each phase drives and the sequences it scores, per family, and
the wall time they take on this machine at the measured cost of one.

Closed-loop episodes, the expert's exports and open-loop scoring (one job per row) all run on
the executor's workers, spread evenly. The costs are
seconds on one worker (one process, one torch thread) measured by ``python
benchmarks/study_episode_cost.py`` (README, "The study"): per closed-loop episode of the
shipped ``map`` (every learned row is a small-config BEV head and costs about this), of
constant velocity and of the expert, and per open-loop sequence scored by ``map``, once with
each map's world raster still to build (the first row of a family, per phase) and once with
it cached (every later row; each further worker builds the rasters once more, ~40 s a family,
left out). An estimate, not a promise: route lengths and traffic vary by episode, and so does
this machine.
"""

from __future__ import annotations

from dataclasses import dataclass

from map_sim.bench import shared_seeds
from map_sim.study.suites import REPLAY_SCENARIO, Suite, replayed_family

LEARNED = "learned"
# benchmarks/study_episode_cost.py --episodes 8, twenty-fourth session, alone on this machine:
# seconds per dev episode. The replay family was not timed: its episodes are the intersection
# family's exported ones, driven at about that family's cost.
CLOSED_EPISODE_S = {
    "intersection-v2": {LEARNED: 1.16, "expert": 0.73, "constant-velocity": 0.28},
    "roundabout-v2": {LEARNED: 0.35, "expert": 0.79, "constant-velocity": 0.12},
    "sumo-intersection-v1": {LEARNED: 0.96, "expert": 2.31, "constant-velocity": 0.13},
}
CLOSED_EPISODE_S[REPLAY_SCENARIO] = CLOSED_EPISODE_S["intersection-v2"]
# seconds per sequence scored open loop: (cold, warm)
OPEN_SEQUENCE_S = {"intersection-v2": (2.19, 0.40), "roundabout-v2": (1.02, 0.41), "sumo-intersection-v1": (2.63, 0.50)}
# benchmarks/bench_map.py, 2 threads, batch 1 (README's speed table): a plan's median time by
# model config against the small config's 18.6 ms (the paper config's 143.4 ms). A head's
# episode costs constant velocity's (the simulator's share) plus the small head's planning share
# times its config's factor, and its open-loop sequence the small head's warm cost times it. The
# paper config's episodes were not timed.
PLAN_FACTORS = {"small": 1.0, "paper": 143.4 / 18.6}


@dataclass(frozen=True)
class Work:
    """One phase's work on one family: ``rows`` policies (or checkpoints) each driving or
    scoring ``units`` episodes in all (closed loop, export) or sequences (open loop), the
    seconds that takes on one worker."""

    phase: str
    family: str
    what: str
    rows: int
    units: int
    seconds: float


def plan_factor(suite: Suite, policy: str) -> float:
    """How many times a small-config head's planning time ``policy`` takes: its config's
    PLAN_FACTORS entry for a head, 1 for a baseline (whose costs are its own)."""
    return PLAN_FACTORS[suite.recipe_of(policy).config] if policy in suite.heads else 1.0


def episode_s(family: str, policy: str, factor: float = 1.0) -> float:
    """Seconds of one closed-loop episode of ``policy`` on ``family`` (a replay family: its
    replays'); a learned head's planning share times ``factor`` (``plan_factor``)."""
    costs = CLOSED_EPISODE_S[REPLAY_SCENARIO if replayed_family(family) else family]
    if policy in costs:
        return costs[policy]
    simulator = costs["constant-velocity"]
    return simulator + (costs[LEARNED] - simulator) * factor


def _open_s(family: str, factors: list[float], sequences: int, first: bool = True) -> float:
    """Seconds to score rows of planning cost ``factors`` (``plan_factor``) on ``sequences``
    sequences in one process: the first row of a phase (``first``) builds each map's world
    raster, the others find it cached."""
    cold, warm = OPEN_SEQUENCE_S[family]
    return sequences * (sum(factors) * warm + (cold - warm) * (first and len(factors) > 0))


def closed_work(suite: Suite) -> list[Work]:
    out = []
    for family in suite.families:
        episodes = suite.openloop_episodes if replayed_family(family) else suite.episodes  # a replay family drives the exports
        rows = [(p, seed) for p, seed in suite.rows() if suite.drives(family, p)]
        shares = [(p, len(shared_seeds(range(episodes), suite.share_of(seed)))) for p, seed in rows]
        out.append(Work("closed", family, f"{episodes} test episodes", len(rows), sum(n for _, n in shares),
                        sum(n * episode_s(family, p, plan_factor(suite, p)) for p, n in shares)))
    return out


def open_work(suite: Suite) -> list[Work]:
    out = []
    for family in (f for f in suite.families if not replayed_family(f)):
        n = suite.openloop_episodes
        out.append(Work("open", family, "export (expert)", 1, n, n * episode_s(family, "expert")))
        rows = [(p, seed) for p, seed in suite.rows() if suite.drives(family, p) and suite.scored_open_loop(p, seed)]
        out.append(Work("open", family, f"{n} sequences", len(rows), len(rows) * n,
                        _open_s(family, [plan_factor(suite, p) for p, _ in rows], n)))
    return out


def sensitivity_work(suite: Suite) -> list[Work]:
    """Each sweep's episodes and sequences; the unperturbed level, shared by every sweep whose
    first level leaves the config at its default, counted once, for the first."""
    out, family, driven = [], suite.sweep_family, set()
    n_open, opened = suite.openloop_episodes, False
    for sweep in suite.sweeps:
        rows = [(p, seed) for p, seed in suite.rows() if suite.swept(sweep, p, seed)]
        runs = [(p, seed, level) for level in sweep.levels for p, seed in rows if (p, seed, sweep.run_name(level)) not in driven]
        driven |= {(p, seed, sweep.run_name(level)) for p, seed, level in runs}
        out.append(Work("sensitivity", family, f"{sweep.name}: {len(sweep.levels)} levels x {suite.sweep_episodes} episodes",
                        len(rows), len(runs) * suite.sweep_episodes,
                        sum(suite.sweep_episodes * episode_s(family, p, plan_factor(suite, p)) for p, _, _ in runs)))
        if sweep.open_loop:
            scored = [(p, seed, level) for p, seed, level in runs if suite.scored_open_loop(p, seed)]
            out.append(Work("sensitivity", family, f"{sweep.name}: open loop, {len(sweep.levels)} levels",
                            len({(p, seed) for p, seed, _ in scored}), len(scored) * n_open,
                            _open_s(family, [plan_factor(suite, p) for p, _, _ in scored], n_open, not opened)))
            opened = opened or bool(scored)
    return out


def evaluation_work(suite: Suite) -> list[Work]:
    """Everything the closed, open and sensitivity phases do for ``suite``, from scratch."""
    return closed_work(suite) + open_work(suite) + sensitivity_work(suite)


def wall_hours(work: list[Work], workers: int) -> float:
    """Hours of wall time: the work spread evenly over ``workers``, as the executors' job
    queues spread it (a phase's last few jobs run on fewer workers: ignored)."""
    return sum(w.seconds for w in work) / workers / 3600
