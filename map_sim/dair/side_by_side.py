"""Open loop beside closed loop on the same SPD sequences (``map-sim bench --spd ROOT --openloop``).

The open-loop half is ``score-openloop --policy`` on the sequences the closed-loop episodes
replayed (UniV2X parity: L2, collision and off-road rates averaged over the 2.5 / 3.5 / 4.5 s
horizons, the challenge score); the closed-loop half is the bench summary of those episodes
and, from their records, how far the ego got against the logged ego. One row per policy: the
comparison the study reports, where a planner good at imitating the log may still crash once
its own plans move it.
"""

from __future__ import annotations

import functools
import json
from collections import Counter
from pathlib import Path

import numpy as np

from map_sim.dair.export import EPISODES
from map_sim.dair.reader import read_spd
from map_sim.dair.score import policy_predictions
from map_sim.dair.targets import planning_targets
from map_sim.metrics.open_loop import score_open_loop
from map_sim.observe.ego_status_noise import EgoStatusPerturbation

# (column, source, key): open-loop (OL) rates are percentages of samples as UniV2X prints
# them, closed-loop (CL) rates fractions of episodes as the bench table prints them.
COLUMNS = (
    ("OL L2 m", "open", "l2"),
    ("OL coll %", "open", "collision_rate"),
    ("OL off %", "open", "offroad_rate"),
    ("CL coll", "closed", "collision_rate"),
    ("CL at-fault", "closed", "at_fault_collision_rate"),
    ("CL off", "closed", "offroad_rate"),
    ("CL success", "closed", "success_rate"),
    ("CL prog/log", "closed", "progress_vs_log"),
)


def open_loop_result(spd_root: Path, sequences: list[str], policy: str, checkpoint: Path | None = None,
                     ego_status: EgoStatusPerturbation | None = None, ego_dt: str = "actual",
                     v2x: V2XConfig | None = None) -> dict:
    """``score-openloop --policy``'s result on ``sequences`` of ``spd_root`` (ego status over
    the ``ego_dt`` intervals), the ego status corrupted by ``ego_status`` if given, with the
    recorded roadside units' messages over ``v2x`` if given."""
    replays, infos, targets = replay_targets(Path(spd_root), tuple(sequences), ego_dt)
    pred, extra = policy_predictions(replays, infos, policy, checkpoint=checkpoint, ego_status=ego_status, v2x=v2x)
    return {"sequences": sorted(replays.samples), **score_open_loop(pred, targets), **extra}


def replay_targets(spd_root: Path, sequences: tuple[str, ...], ego_dt: str):
    """``read_spd`` and ``planning_targets`` of ``sequences``, kept for the next call on the
    same tree (a study scores every row on one export: ~0.4 s a sequence each time). Keyed by
    the tree's cooperative table as well, so a tree written again is read again."""
    table = Path(spd_root) / "cooperative" / "data_info.json"
    return _replay_targets(Path(spd_root).resolve(), sequences, ego_dt, table.stat().st_mtime_ns if table.exists() else 0)


@functools.lru_cache(maxsize=4)
def _replay_targets(spd_root: Path, sequences: tuple[str, ...], ego_dt: str, _version: int):
    replays = read_spd(spd_root, list(sequences))
    return (replays, *planning_targets(replays, ego_dt))


def progress_vs_log(records: list[dict]) -> float:
    """The ego's route progress over the logged ego's at the episode's end, summed over the
    episodes (1 = as far as the log; NaN without replayed episodes)."""
    logs = [r["log"] for r in records if "log" in r]
    driven, logged = sum(x["progress_m"] for x in logs), sum(x["log_progress_m"] for x in logs)
    return driven / logged if logged > 0 else float("nan")


def side_by_side_row(open_loop: dict, closed_summary: dict, records: list[dict]) -> dict[str, float]:
    """One policy's row: column name -> value (see ``COLUMNS``)."""
    closed = {k: v["mean"] for k, v in closed_summary["metrics"].items()}
    closed["progress_vs_log"] = progress_vs_log(records)
    sources = {"open": {k: open_loop[k]["avg"] for k in ("l2", "collision_rate", "offroad_rate")}, "closed": closed}
    return {name: float(sources[src][key]) for name, src, key in COLUMNS}


def logged_outcomes(spd_root: Path, sequences: list[str]) -> dict[str, int]:
    """How the simulator episodes behind ``sequences`` ended (termination -> count), from the
    export's ``episodes.json``; {} for a root without one (real data)."""
    path = Path(spd_root) / EPISODES
    if not path.exists():
        return {}
    episodes = json.loads(path.read_text())
    return dict(Counter(episodes[s]["termination"] for s in sequences if s in episodes))


def episode_records(out_dir: Path, seeds: list[int]) -> list[dict]:
    """The records of ``seeds`` in a bench run's ``episodes.jsonl``."""
    wanted = set(seeds)
    lines = (Path(out_dir) / "episodes.jsonl").read_text().splitlines()
    return [r for r in (json.loads(line) for line in lines if line.strip()) if r["seed"] in wanted]


def format_cell(value: float) -> str:
    return "–" if not np.isfinite(value) else f"{value:.3g}"
