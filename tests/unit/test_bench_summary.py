import pytest

from pathlib import Path

from map_sim.bench import BenchRun, by_route_command, count_terminations, shared_seeds
from map_sim.runs.jobs import PolicyRecipe
from map_sim.metrics.registry import METRICS


def record(command, termination, success, completion):
    metrics = dict.fromkeys(METRICS, 0.0) | {"success": success, "route_completion": completion}
    out = {"termination": termination, "metrics": metrics}
    return out | ({"route_command": command} if command else {})


def test_count_terminations_is_sorted_and_complete():
    records = [record("left", t, 0.0, 0.5) for t in ("offroad", "collision", "offroad")]
    assert list(count_terminations(records).items()) == [("collision", 1), ("offroad", 2)]


def test_groups_by_route_command_with_their_own_means():
    records = [
        record("left", "offroad", 0.0, 0.2),
        record("left", "offroad", 0.0, 0.4),
        record("forward", "route_end", 1.0, 1.0),
        record("forward", "collision", 0.0, 0.5),
        record("right", "route_end", 1.0, 1.0),
        record(None, "route_end", 1.0, 1.0),  # written before route_command existed: left out
    ]
    groups = by_route_command(records)
    assert list(groups) == ["forward", "left", "right"]
    assert [g["episodes"] for g in groups.values()] == [2, 2, 1]
    assert groups["left"]["terminations"] == {"offroad": 2}
    assert groups["forward"]["terminations"] == {"collision": 1, "route_end": 1}
    assert groups["left"]["metrics"]["route_completion"]["mean"] == pytest.approx(0.3)
    assert groups["forward"]["metrics"]["success_rate"]["mean"] == pytest.approx(0.5)
    assert groups["right"]["metrics"]["success_rate"]["mean"] == 1.0


def test_no_route_commands_gives_no_groups():
    assert by_route_command([record(None, "route_end", 1.0, 1.0)]) == {}


def test_runs_sharing_the_seeds_drive_each_once():
    seeds = list(range(100, 107))
    parts = [BenchRun(PolicyRecipe("map"), Path("x"), (k, 3)).seeds(seeds) for k in range(3)]
    assert parts == [[100, 103, 106], [101, 104], [102, 105]]
    assert shared_seeds(range(7), (1, 3)) == [1, 4]


@pytest.mark.parametrize(("share", "seeds", "message"), [
    ((3, 3), [1, 2, 3], r"map: share \(3, 3\) must be \(k, n\) with 0 <= k < n"),
    ((0, 3), [1, 2], "map: 2 episodes cannot be shared by 3 runs"),
])
def test_a_bad_share_is_refused_naming_the_policy(share, seeds, message):
    with pytest.raises(ValueError, match=message):
        BenchRun(PolicyRecipe("map"), Path("x"), share).seeds(seeds)
