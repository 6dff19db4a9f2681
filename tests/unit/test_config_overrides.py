"""``--set KEY=VALUE`` on the run config: every kind of field, and one-line refusals."""

import pytest

from map_sim.config_overrides import apply_overrides
from map_sim.rollout import RunConfig
from tests.cli_runner import assert_one_line_error, invoke


def test_overrides_reach_nested_fields_of_every_type():
    config = apply_overrides(RunConfig(), [
        "observation.perception.dropout=0.3", "observation.signals=true", "observation.can_bus_dt=fixed",
        "observation.agent_history_s=0.0, 1.0", "time_limit_s=12", "sim_hz=20", "observation.ego_status.drop=0.25",
    ])
    obs = config.observation
    assert (obs.perception.dropout, obs.signals, obs.can_bus_dt, obs.agent_history_s) == (0.3, True, "fixed", (0.0, 1.0))
    assert (config.time_limit_s, config.sim_hz, obs.ego_status.drop) == (12.0, 20, 0.25)
    assert apply_overrides(config, ["time_limit_s=none"]).time_limit_s is None
    assert obs.perception.jitter_m == RunConfig().observation.perception.jitter_m  # the rest untouched


@pytest.mark.parametrize(("assignment", "message"), [
    ("dropout", "'dropout': expected KEY=VALUE"),
    ("observation.nope=1", "unknown field 'nope' of ObservationConfig; valid: grid, agent_history_s"),
    ("observation.perception=1", "observation.perception is a group of fields; set one of observation.perception.range_m"),
    ("sim_hz.x=1", "sim_hz is a value, not a group of fields"),
    ("sim_hz=2.5", "expected int, got '2.5'"),
    ("observation.signals=yes", "expected true or false, got 'yes'"),
    ("observation.perception.dropout=2", "PerceptionConfig.dropout must be <= 1"),
])
def test_bad_overrides_name_the_assignment(assignment, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace("[", r"\[")) as info:
        apply_overrides(RunConfig(), [assignment])
    assert str(info.value).startswith(f"{assignment}: ") or assignment == "dropout"


def test_bench_refuses_a_bad_override_in_one_line(tmp_path):
    r = invoke("bench", "--episodes", "1", "--no-calibrate", "--out", tmp_path, "--set", "observation.ego_status.drop=1")
    assert_one_line_error(r, "--set observation.ego_status.drop=1: EgoStatusPerturbation.drop must be in [0, 1)")
