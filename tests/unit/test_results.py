"""Result files: one line per episode, resumed only into the same run, recovered after a kill."""

import json

import pytest

from map_sim.metrics.registry import METRICS
from map_sim.results import EpisodeFileError, EpisodeWriter, comparable_summary, read_episodes, write_summary

RUN = {"scenario": "intersection-v1", "policy": "expert", "checkpoint": None, "checkpoint_sha256": None,
       "config_hash": "abc", "config": {"sim_hz": 10, "time_limit_s": None}}


def record(seed, **overrides):
    rec = {"scenario": "intersection-v1", "policy": "expert", "checkpoint_sha256": None, "config_hash": "abc",
           "seed": seed, "termination": "route_end", "metrics": {name: 0.0 for name in METRICS}}
    rec.update(overrides)
    return rec


def test_append_flushes_each_line_and_resumes(tmp_path):
    w = EpisodeWriter(tmp_path, RUN)
    w.append(record(0))
    w.append(record(1))
    lines = (tmp_path / "episodes.jsonl").read_text().splitlines()
    assert [json.loads(x)["seed"] for x in lines] == [0, 1]
    assert EpisodeWriter(tmp_path, RUN).done_seeds == {0, 1}
    assert json.loads((tmp_path / "run.json").read_text()) == RUN


def test_refuses_a_directory_of_another_policy(tmp_path):
    EpisodeWriter(tmp_path, RUN).append(record(0))
    with pytest.raises(EpisodeFileError, match="policy 'expert' here, 'map' now"):
        EpisodeWriter(tmp_path, {**RUN, "policy": "map"})


def test_refuses_another_config_naming_the_field(tmp_path):
    EpisodeWriter(tmp_path, RUN).append(record(0))
    other = {**RUN, "config_hash": "def", "config": {"sim_hz": 10, "time_limit_s": 0.1}}
    with pytest.raises(EpisodeFileError, match=r"config.time_limit_s None here, 0.1 now\); choose another --out"):
        EpisodeWriter(tmp_path, other)


def test_an_episode_line_of_another_run_is_refused_even_without_run_json(tmp_path):
    (tmp_path / "episodes.jsonl").write_text(json.dumps(record(0, config_hash="zzz")) + "\n")
    with pytest.raises(EpisodeFileError, match=r"episodes.jsonl:1: an episode of another run \(config_hash 'zzz'"):
        EpisodeWriter(tmp_path, RUN)


def test_a_truncated_last_line_is_dropped_and_its_episode_rerun(tmp_path):
    text = json.dumps(record(0)) + "\n" + json.dumps(record(1))[:40]
    (tmp_path / "episodes.jsonl").write_text(text)
    w = EpisodeWriter(tmp_path, RUN)
    assert w.done_seeds == {0} and len(w.recovered) == 1 and "episodes.jsonl:2: incomplete last line" in w.recovered[0]
    w.append(record(1))
    assert [json.loads(x)["seed"] for x in (tmp_path / "episodes.jsonl").read_text().splitlines()] == [0, 1]


def test_reading_episodes_writes_nothing_and_leaves_out_a_cut_last_line(tmp_path):
    text = "\n" + json.dumps(record(4)) + "\n\n" + json.dumps(record(5))[:40]
    (tmp_path / "episodes.jsonl").write_text(text)
    episodes = read_episodes(tmp_path / "episodes.jsonl")
    assert [r["seed"] for r in episodes.records] == [4] and episodes.lines == [2]
    assert episodes.recovered == [f"{tmp_path / 'episodes.jsonl'}:4: incomplete last line dropped; its episode runs again"]
    assert not episodes.complete
    assert (tmp_path / "episodes.jsonl").read_text() == text and sorted(p.name for p in tmp_path.iterdir()) == ["episodes.jsonl"]


def test_a_complete_last_line_without_newline_is_kept(tmp_path):
    (tmp_path / "episodes.jsonl").write_text(json.dumps(record(0)))
    w = EpisodeWriter(tmp_path, RUN)
    w.append(record(1))
    assert w.done_seeds == {0, 1} and len((tmp_path / "episodes.jsonl").read_text().splitlines()) == 2


@pytest.mark.parametrize(
    "bad, message",
    [
        ({"seed": None}, "field 'seed' must be an integer >= 0, got None"),
        ({"seed": "3"}, "field 'seed' must be an integer >= 0, got '3'"),
        ({"metrics": None}, "field 'metrics' missing or not an object"),
        ({"metrics": {**{n: 0.0 for n in METRICS}, "score": "high"}}, "field 'metrics.score' must be a finite number, got 'high'"),
        ({"metrics": {**{n: 0.0 for n in METRICS}, "score": float("nan")}}, "field 'metrics.score' must be a finite number"),
        ({"metrics": {**{n: 0.0 for n in METRICS}, "success": 7}}, "field 'metrics.success' = 7 is a rate outside [0, 1]"),
        ({"termination": None}, "field 'termination' must be one of route_end, collision, offroad, time_limit, backend_error, got None"),
    ],
)
def test_hand_edited_lines_name_file_line_and_field(tmp_path, bad, message):
    lines = [json.dumps(record(0)), json.dumps({**record(1), **bad}), json.dumps(record(2))]
    (tmp_path / "episodes.jsonl").write_text("\n".join(lines) + "\n")
    with pytest.raises(EpisodeFileError) as exc:
        EpisodeWriter(tmp_path, RUN)
    assert "episodes.jsonl:2: " in str(exc.value) and message in str(exc.value)


def test_a_garbled_middle_line_is_an_error_not_a_recovery(tmp_path):
    (tmp_path / "episodes.jsonl").write_text(json.dumps(record(0)) + "\nnot json\n" + json.dumps(record(2)) + "\n")
    with pytest.raises(EpisodeFileError, match=r"episodes.jsonl:2: not an episode record"):
        EpisodeWriter(tmp_path, RUN)


def test_a_duplicated_seed_is_refused(tmp_path):
    (tmp_path / "episodes.jsonl").write_text(json.dumps(record(3)) + "\n" + json.dumps(record(3)) + "\n")
    with pytest.raises(EpisodeFileError, match=r"episodes.jsonl:2: seed 3 is recorded twice \(also line 1\)"):
        EpisodeWriter(tmp_path, RUN)


def test_summary_carries_versions_and_metric_version(tmp_path):
    path = write_summary(tmp_path, {"scenario": "x"})
    data = json.loads(path.read_text())
    assert data["metric_version"] == "1" and "highway-env" in data["versions"] and data["scenario"] == "x"


def test_comparable_summary_drops_only_wall_clock_and_executor():
    metrics = {"plan_latency_ms": {"mean": 3.0}, "plan_over_budget": {"mean": 0.0}, "score": {"mean": 0.5}}
    s = {"scenario": "x", "executor": {"kind": "ray"}, "versions": {}, "metrics": metrics,
         "by_command": {"left": {"episodes": 1, "metrics": metrics}}}
    out = comparable_summary(s)
    assert out == {"scenario": "x", "metrics": {"score": {"mean": 0.5}},
                   "by_command": {"left": {"episodes": 1, "metrics": {"score": {"mean": 0.5}}}}}
