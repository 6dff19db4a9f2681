"""Hostile input, fuzzed: CLI flags, predictions files and SPD trees. Whatever hypothesis
draws, a command either succeeds with finite numbers or fails with one ``error:`` line naming
the flag or file, never a traceback."""

import json
import math
import os
import shutil
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.cli_runner import assert_one_line_error, invoke

# CI runs 25 fixed examples per test; FUZZ_EXAMPLES=N runs N fresh random ones (a bug hunt).
EXAMPLES = os.environ.get("FUZZ_EXAMPLES")
FUZZ = settings(max_examples=int(EXAMPLES or 25), derandomize=EXAMPLES is None, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])

numbers = st.one_of(
    st.integers(-10**6, 10**6).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(["", "abc", "1e400", "-0", "0x10", "1,5", " 3 "]),
)


def _finite(tree) -> bool:
    if isinstance(tree, dict):
        return all(_finite(v) for v in tree.values())
    if isinstance(tree, list):
        return all(_finite(v) for v in tree)
    return not isinstance(tree, float) or math.isfinite(tree)


def _check(result, out: Path, flags: list[str] | None = None):
    """Success with a finite summary, or exactly one error line (naming a flag, if given)."""
    if result.exit_code == 0:
        summary = json.loads((out / "summary.json").read_text())
        assert _finite(summary), summary
        return
    line = assert_one_line_error(result)
    if flags is not None:
        assert any(f in line for f in flags), line


@FUZZ
@given(
    sim_hz=st.one_of(st.integers(1, 20).map(str), numbers),
    plan_hz=st.one_of(st.sampled_from(["1", "2", "2.5", "5"]), numbers),
    time_limit=st.one_of(st.floats(0.1, 1.5).map(repr), numbers),
    on_collision=st.sampled_from(["end", "continue", "bounce", "", "END"]),
    seed=st.one_of(st.integers(0, 50).map(str), numbers),
    executor=st.sampled_from(["local", "threads", "", "Local"]),
    episode_timeout=st.one_of(st.none(), numbers),
    retries=st.one_of(st.integers(0, 2).map(str), numbers),
)
def test_bench_flags(tmp_path, sim_hz, plan_hz, time_limit, on_collision, seed, executor, episode_timeout, retries):
    out = Path(tempfile.mkdtemp(dir=tmp_path))
    args = ["bench", "--policy", "constant-velocity", "--no-calibrate", "--episodes", "1", "--out", out,
            "--sim-hz", sim_hz, "--plan-hz", plan_hz, "--time-limit", time_limit, "--on-collision", on_collision,
            "--seed", seed, "--executor", executor, "--retries", retries]
    if episode_timeout is not None:
        args += ["--episode-timeout", episode_timeout]
    flags = ["--sim-hz", "--plan-hz", "--time-limit", "--on-collision", "--seed", "--executor", "--episode-timeout",
             "--retries", "--workers"]
    result = invoke(*args)
    if result.exit_code == 1:  # episodes that failed (a tiny --episode-timeout): listed, summary written
        assert "failed: constant-velocity seed" in result.stderr and _finite(json.loads((out / "summary.json").read_text()))
        return
    _check(result, out, flags)


json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-10**20, 10**20), st.floats(), st.text(max_size=8)),
    lambda children: st.lists(children, max_size=12) | st.dictionaries(st.text(max_size=6), children, max_size=4),
    max_leaves=40,
)


@pytest.fixture(scope="module")
def tokens(small_spd):
    return list(json.loads((small_spd / "expert_predictions.json").read_text()))


@FUZZ
@given(data=st.data())
def test_predictions_files(small_spd, tokens, tmp_path, data):
    good = json.loads((small_spd / "expert_predictions.json").read_text())
    kind = data.draw(st.sampled_from(["replace-one", "whole-file", "list-of-rows"]))
    if kind == "replace-one":
        preds = dict(good)
        preds[data.draw(st.sampled_from(tokens))] = data.draw(json_values)
    elif kind == "whole-file":
        preds = data.draw(json_values)
    else:
        preds = [{"token": t, "planning_traj": data.draw(json_values) if i == 0 else good[t]} for i, t in enumerate(tokens)]
    path = Path(tempfile.mkdtemp(dir=tmp_path)) / "p.json"
    path.write_text(json.dumps(preds))
    out = path.parent / "out"
    result = invoke("score-openloop", "--spd", small_spd, "--predictions", path, "--out", out)
    _check(result, out, [str(path)])


def _paths(tree, prefix=()):
    """Every (key path) into a JSON tree, leaves and inner nodes."""
    yield prefix
    if isinstance(tree, dict):
        for k, v in tree.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(tree, list):
        for i, v in enumerate(tree[:3]):  # the first few rows stand for the rest
            yield from _paths(v, (*prefix, i))


def _set(tree, path, value):
    if not path:
        return value
    target = tree
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    return tree


@pytest.fixture(scope="module")
def spd_files(small_spd):
    files = [small_spd / "vehicle-side/data_info.json", small_spd / "cooperative/data_info.json"]
    for pattern in ("vehicle-side/calib/novatel_to_world/*.json", "vehicle-side/calib/lidar_to_novatel/*.json",
                    "cooperative/label/*.json", "maps/*.json"):
        files.append(sorted(small_spd.glob(pattern))[2 if "label" in pattern or "calib" in pattern else 0])
    return files


@FUZZ
@given(data=st.data())
def test_spd_trees(small_spd, spd_files, tmp_path, data):
    root = Path(tempfile.mkdtemp(dir=tmp_path)) / "spd"
    shutil.copytree(small_spd, root)
    source = data.draw(st.sampled_from(spd_files))
    target = root / source.relative_to(small_spd)
    tree = json.loads(target.read_text())
    path = data.draw(st.sampled_from(list(_paths(tree))))
    value = data.draw(json_values)
    target.write_text(json.dumps(_set(tree, path, value)))
    skip_bad = data.draw(st.booleans())
    out = root.parent / "out"
    result = invoke("score-openloop", "--spd", root, "--predictions", root / "expert_predictions.json", "--out", out,
                    *(["--skip-bad"] if skip_bad else []))
    # The error names a file of the tree (the one edited, or one it points to) or the predictions.
    _check(result, out, [str(root)])
