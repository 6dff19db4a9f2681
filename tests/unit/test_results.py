import json

import pytest

from map_sim.results import EpisodeFileError, EpisodeWriter, write_summary


def test_append_flushes_each_line_and_resumes(tmp_path):
    w = EpisodeWriter(tmp_path, "intersection-v1", "expert")
    w.append({"scenario": "intersection-v1", "policy": "expert", "seed": 0})
    w.append({"scenario": "intersection-v1", "policy": "expert", "seed": 1})
    lines = (tmp_path / "episodes.jsonl").read_text().splitlines()
    assert [json.loads(x)["seed"] for x in lines] == [0, 1]
    assert EpisodeWriter(tmp_path, "intersection-v1", "expert").done_seeds == {0, 1}


def test_refuses_a_file_from_another_run(tmp_path):
    EpisodeWriter(tmp_path, "intersection-v1", "expert").append(
        {"scenario": "intersection-v1", "policy": "expert", "seed": 0}
    )
    with pytest.raises(EpisodeFileError, match="holds expert on intersection-v1"):
        EpisodeWriter(tmp_path, "intersection-v1", "map")


def test_malformed_line_names_file_and_line(tmp_path):
    (tmp_path / "episodes.jsonl").write_text('{"scenario": "a", "policy": "b", "seed": 0}\nnot json\n')
    with pytest.raises(EpisodeFileError, match=r"episodes.jsonl:2"):
        EpisodeWriter(tmp_path, "a", "b")


def test_summary_carries_versions_and_metric_version(tmp_path):
    path = write_summary(tmp_path, {"scenario": "x"})
    data = json.loads(path.read_text())
    assert data["metric_version"] == "1" and "highway-env" in data["versions"] and data["scenario"] == "x"
