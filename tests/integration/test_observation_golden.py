"""The observation a policy sees, bit for bit, against a golden record (issue 15's guard).

Any speed-up of the observation builder must keep these hashes: the BEV, the CAN-bus vector
and the privileged map masks at every planner call of two short expert episodes. A change
that alters them on purpose regenerates the file (delete it and run the test once) and says
why in its commit. The states come from the simulator, so a change to highway-env or to the
expert shows up here too.
"""

import hashlib
import json
from pathlib import Path

import pytest

from map_sim.policy import make_policy
from map_sim.rollout import RunConfig, run_episode
from map_sim.scenarios import get_scenario
from map_sim.sinks import EpisodeSink

GOLDEN = Path(__file__).resolve().parents[1] / "golden" / "observations.json"
EPISODES = (("intersection-v2", 100014), ("roundabout-v2", 100012))


class Hashes(EpisodeSink):
    needs_privileged = True

    def __init__(self) -> None:
        self.rows: list[dict] = []

    def on_observation(self, observation) -> None:
        def sha(array) -> str:
            return hashlib.sha256(array.tobytes()).hexdigest()[:16]

        self.rows.append({
            "time": round(observation.time, 6),
            "bev": sha(observation.bev),
            "can_bus": sha(observation.can_bus.vector()),
            "command": int(observation.command),
            "map_masks": sha(observation.privileged.map_masks),
        })


def observed() -> dict[str, list[dict]]:
    out = {}
    for scenario, seed in EPISODES:
        sink = Hashes()
        run_episode(get_scenario(scenario), make_policy("expert"), seed, RunConfig(time_limit_s=6.0), sinks=(sink,))
        out[f"{scenario}/{seed}"] = sink.rows
    return out


def test_observations_are_bit_for_bit_the_golden_ones():
    got = observed()
    if not GOLDEN.exists():  # pragma: no cover - writes the file once, on purpose
        GOLDEN.write_text(json.dumps(got, indent=1))
        pytest.fail(f"wrote {GOLDEN}; commit it and rerun")
    want = json.loads(GOLDEN.read_text())
    for key in want:
        assert len(got[key]) == len(want[key]) > 10, key
        for a, b in zip(got[key], want[key]):
            assert a == b, f"{key} at t = {b['time']} s"
