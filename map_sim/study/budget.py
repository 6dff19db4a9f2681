"""What a suite's evaluation phase costs, counted before anything runs (``map-sim study
--phase plan``): the episodes each phase drives and the sequences it scores, per family, and
the wall time they take on this machine's workers at the measured cost of one.

The costs are seconds on one worker (one process, one torch thread) per closed-loop episode of
a small-config BEV head (every learned row costs about this; the baselines less, so the
estimate is an upper bound for them) and per open-loop sequence scored, measured by
``python benchmarks/study_episode_cost.py`` (README, "The study"). An estimate, not a promise:
route lengths and traffic vary by episode, and so does this machine.
"""

from __future__ import annotations

from dataclasses import dataclass

from map_sim.study.suites import REPLAY_SCENARIO, Suite, replayed_family

# benchmarks/study_episode_cost.py --episodes 10, twenty-third session, one process beside one
# training chain (so upper bounds): seconds per episode of the shipped map / per sequence.
CLOSED_EPISODE_S = {"intersection-v2": 3.2, "roundabout-v2": 1.0, "sumo-intersection-v1": 2.0, REPLAY_SCENARIO: 2.0}
EXPORT_EPISODE_S = {"intersection-v2": 1.3, "roundabout-v2": 1.3, "sumo-intersection-v1": 2.0}  # the expert's
OPEN_SEQUENCE_S = {"intersection-v2": 3.3, "roundabout-v2": 1.5, "sumo-intersection-v1": 3.0}


@dataclass(frozen=True)
class Work:
    """One phase's work on one family: ``rows`` policies (or checkpoints) each driving or
    scoring ``units`` episodes in all (closed loop, export) or sequences (open loop), and the
    seconds that takes on one worker."""

    phase: str
    family: str
    what: str
    rows: int
    units: int
    seconds: float


def _closed_cost(family: str) -> float:
    return CLOSED_EPISODE_S[REPLAY_SCENARIO if replayed_family(family) else family]


def closed_work(suite: Suite) -> list[Work]:
    out = []
    for family in suite.families:
        episodes = suite.openloop_episodes if replayed_family(family) else suite.episodes  # a replay family drives the exports
        rows = [(p, seed) for p, seed in suite.rows() if suite.drives(family, p)]
        units = sum(episodes // suite.share_of(seed)[1] + (suite.share_of(seed)[0] < episodes % suite.share_of(seed)[1])
                    for _, seed in rows)
        out.append(Work("closed", family, f"{episodes} test episodes", len(rows), units, units * _closed_cost(family)))
    return out


def open_work(suite: Suite) -> list[Work]:
    out = []
    for family in (f for f in suite.families if not replayed_family(f)):
        out.append(Work("open", family, "export (expert)", 1, suite.openloop_episodes,
                        suite.openloop_episodes * EXPORT_EPISODE_S[family]))
        rows = [(p, seed) for p, seed in suite.rows() if suite.drives(family, p) and suite.scored_open_loop(p, seed)]
        units = len(rows) * suite.openloop_episodes
        out.append(Work("open", family, f"{suite.openloop_episodes} sequences", len(rows), units,
                        units * OPEN_SEQUENCE_S[family]))
    return out


def sensitivity_work(suite: Suite) -> list[Work]:
    out = []
    family = suite.sweep_family
    for sweep in suite.sweeps:
        rows = [(p, seed) for p, seed in suite.rows() if suite.swept(sweep, p, seed)]
        units = len(rows) * suite.sweep_episodes * len(sweep.levels)
        out.append(Work("sensitivity", family, f"{sweep.name}: {len(sweep.levels)} levels x {suite.sweep_episodes} episodes",
                        len(rows), units, units * _closed_cost(family)))
        if sweep.open_loop:
            scored = [(p, seed) for p, seed in rows if suite.scored_open_loop(p, seed)]
            units = len(scored) * suite.openloop_episodes * len(sweep.levels)
            out.append(Work("sensitivity", family, f"{sweep.name}: open loop, {len(sweep.levels)} levels",
                            len(scored), units, units * OPEN_SEQUENCE_S[family]))
    return out


def evaluation_work(suite: Suite) -> list[Work]:
    """Everything the closed, open and sensitivity phases do for ``suite``, from scratch."""
    return closed_work(suite) + open_work(suite) + sensitivity_work(suite)


def wall_hours(work: list[Work], workers: int) -> float:
    """Hours of wall time on ``workers`` workers: the work spread evenly, as the executors'
    job queues spread it (a phase's last few episodes run on fewer workers; ignored)."""
    return sum(w.seconds for w in work) / workers / 3600
