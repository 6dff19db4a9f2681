import pytest

from map_sim.bench import by_route_command, count_terminations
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
