"""Cooperation in the closed loop: a message arrives exactly its latency late and where it
belongs in the ego frame, a lost one is never used, bytes per second are the serialised sizes
times the rate, and a run with a link is, for a planner that ignores it, the run without."""

import numpy as np
import pytest

from map_sim.geometry import to_local, wrap_angle
from map_sim.observe.bev import PerceptionConfig
from map_sim.observe.builder import ObservationConfig
from map_sim.rollout import ClosedLoop, RunConfig, run_episode
from map_sim.scenarios import get_scenario
from map_sim.sinks import EpisodeSink
from map_sim.types import Plan
from map_sim.v2x.accounting import v2x_accounting
from map_sim.v2x.channel import ChannelConfig
from map_sim.v2x.link import V2XConfig

SCENARIO, SEED = "intersection-v2", 1000
AHEAD = Plan(np.column_stack([np.arange(1, 11) * 3.0, np.zeros(10)]))  # 6 m/s straight on


def _loop(payload, perception=PerceptionConfig(), **channel):
    config = RunConfig(time_limit_s=6.0, observation=ObservationConfig(
        perception=perception, v2x=V2XConfig(payload, ChannelConfig(**channel))))
    loop = ClosedLoop(get_scenario(SCENARIO), config)
    loop.reset(SEED)
    return loop


def _drive(loop, calls=10):
    """Observations at ``calls`` planner calls, driving straight on."""
    seen = []
    for _ in range(calls):
        seen.append(loop.observe(False))
        if loop.advance(AHEAD):
            break
    return seen


def test_a_message_is_exactly_its_latency_old_and_the_ego_sees_itself_where_it_was():
    loop = _loop("boxes", PerceptionConfig(jitter_m=0.0), latency_ms=300)
    try:
        observations = _drive(loop)
        assert observations[0].v2x == ()  # at t = 0 nothing has arrived yet
        for obs in observations[1:]:
            (message,) = obs.v2x
            assert message.age_s == pytest.approx(0.3) and message.capture_s == pytest.approx(obs.time - 0.3)
            then = next(w for w in loop.history if abs(w.time - message.capture_s) < 1e-9)
            now = next(w for w in loop.history if abs(w.time - obs.time) < 1e-9)
            # the unit saw the ego (id -2) at its pose 0.3 s ago: in the ego frame now, behind it
            (me,) = message.boxes[message.ids == -2]
            assert me[:2] == pytest.approx(to_local(then.ego.xy, now.ego.xy, now.ego.heading), abs=1e-4)
            assert me[2] == pytest.approx(float(wrap_angle(then.ego.heading - now.ego.heading)), abs=1e-5)
            others = {int(i): b for i, b in zip(message.ids, message.boxes) if i != -2}
            for slot in np.flatnonzero(then.agents.valid):
                if int(then.agents.ids[slot]) in others:
                    want = to_local(then.agents.xy[slot], now.ego.xy, now.ego.heading)
                    assert others[int(then.agents.ids[slot])][:2] == pytest.approx(want, abs=1e-4)
    finally:
        loop.close()


@pytest.mark.parametrize(("payload", "layer"), [("bev", "road_surface"), ("map", "drivable")])
def test_the_units_road_lands_on_the_egos_true_drivable_area(payload, layer):
    # Registration end to end: the unit renders from its own pose, the ego resamples into its
    # frame; a rotation or offset error would put the unit's road off the ground-truth road.
    loop = _loop(payload, PerceptionConfig(jitter_m=0.0))
    try:
        for _ in range(6):
            obs = loop.observe(True)
            if obs.v2x:
                (message,) = obs.v2x
                road = message.raster[message.channels.index(layer)] > 0
                truth = obs.privileged.map_masks[0] > 0
                assert road.sum() > 1000 and (road & truth).sum() / road.sum() > 0.98  # measured 0.99
                assert (road & ~(obs.bev[obs.channels.index("road_surface")] > 0)).sum() > 100  # and road the ego does not see
            if loop.advance(AHEAD):
                break
    finally:
        loop.close()


def test_a_lost_message_is_never_used():
    loop = _loop("boxes", loss=0.6, burst=2.0, latency_ms=100)
    try:
        observations = _drive(loop, calls=12)
        (deliveries,) = loop.builder.link.traffic(loop.history).deliveries
        lost = {round(d.sent_s, 6) for d in deliveries if d.dropped == "lost"}
        assert lost  # the test means something
        for obs in observations:
            for message in obs.v2x:
                assert round(message.capture_s, 6) not in lost
                arrived = [d for d in deliveries if d.received and d.arrival_s <= obs.time + 1e-9]
                assert message.capture_s == pytest.approx(max(d.sent_s for d in arrived))  # the freshest that came
    finally:
        loop.close()


def test_bytes_per_second_are_the_serialised_size_times_the_frame_rate():
    loop = _loop("bev")
    try:
        _drive(loop, calls=4)
        accounting = v2x_accounting(loop.log("test"))["v2x"]
    finally:
        loop.close()
    size = 16 + 5 * 200 * 200 // 8  # header + five bit-packed 200 x 200 layers
    assert accounting["sent_bytes_per_s"] == pytest.approx(size * 10)  # one message per 10 Hz frame
    assert accounting["received_bytes_per_s"] == pytest.approx(size * 10) and accounting["received_fraction"] == 1.0
    assert accounting["messages"] == 4 * 5 + 1 and accounting["dropped"] == {"range": 0, "bandwidth": 0, "lost": 0}


class _Observations(EpisodeSink):
    def __init__(self):
        self.seen = []

    def on_observation(self, observation):
        self.seen.append(observation)


def test_a_planner_that_ignores_the_link_drives_exactly_as_without_it():
    from policies.map.policy import MapPolicy

    runs = {}
    for payload in ("none", "bev"):
        sink = _Observations()
        config = RunConfig(time_limit_s=5.0, observation=ObservationConfig(v2x=V2XConfig(payload, ChannelConfig(latency_ms=200))))
        log = run_episode(get_scenario(SCENARIO), MapPolicy(), SEED, config, sinks=(sink,))
        runs[payload] = (log, sink.seen)
    (plain, plain_obs), (linked, linked_obs) = runs["none"], runs["bev"]
    assert plain.v2x is None and linked.v2x is not None and linked_obs[-1].v2x
    assert [f.world.ego for f in plain.frames] == [f.world.ego for f in linked.frames]
    assert [f.control for f in plain.frames] == [f.control for f in linked.frames]
    assert all(np.array_equal(a.bev, b.bev) and a.can_bus == b.can_bus for a, b in zip(plain_obs, linked_obs))


def test_a_cooperative_head_trains_on_fused_bevs_and_drives_with_the_link(tmp_path):
    from map_sim.dataset import SampleSet, collect
    from policies.map.checkpoint import load_checkpoint
    from policies.map.policy import MapPolicy, MapV2xMapPolicy
    from policies.map.train import TrainConfig, train
    from tests.cli_runner import invoke

    config = RunConfig(time_limit_s=4.0, observation=ObservationConfig(v2x=V2XConfig("bev")))
    collect(SCENARIO, 2, 1008, tmp_path / "data", config=config)  # 1008 trains, 1009 validates
    data = SampleSet.open(tmp_path / "data")
    assert data.meta["v2x"] == "bev"
    train(tmp_path / "data", "small", tmp_path / "coop.safetensors", cfg=TrainConfig(epochs=1, batch_size=8, threads=1))
    assert load_checkpoint(tmp_path / "coop.safetensors")[0].cfg.cooperative == "bev"
    with pytest.raises(ValueError, match="trained with cooperative input 'bev', not 'none'"):
        MapPolicy(checkpoint=tmp_path / "coop.safetensors")
    with pytest.raises(ValueError, match="trained with cooperative input 'bev', not 'map'"):
        MapV2xMapPolicy(checkpoint=tmp_path / "coop.safetensors")  # the head of the unit's map payload
    r = invoke("bench", "--scenario", SCENARIO, "--split", "dev", "--episodes", "1", "--policy", "map-v2x-bev",
               "--checkpoint", tmp_path / "coop.safetensors", "--no-calibrate", "--v2x", "bev", "--latency-ms", "100",
               "--time-limit", "3", "--workers", "1", "--out", tmp_path / "bench")
    assert r.exit_code == 0, r.stderr
    import json

    summary = json.loads((tmp_path / "bench" / "summary.json").read_text())
    assert summary["v2x"]["payload"] == "bev" and summary["v2x"]["sent_bytes_per_s"] == pytest.approx(25016 * 10)
    assert summary["config"]["observation"]["v2x"]["channel"]["latency_ms"] == 100


@pytest.mark.parametrize(("args", "message"), [
    (("--v2x", "lidar"), "--v2x: 'lidar' is not one of none, bev, boxes, map"),
    (("--v2x", "bev", "--loss", "1"), "--loss: loss must be in [0, 1)"),
    (("--v2x", "boxes", "--bandwidth", "0"), "--bandwidth: bandwidth_bps must be a finite number > 0"),
    (("--scenario", "roundabout", "--v2x", "map"), "--v2x: scenario roundabout-v2 declares no roadside units"),
])
def test_bad_v2x_flags_are_one_line_errors(tmp_path, args, message):
    from tests.cli_runner import assert_one_line_error, invoke

    assert_one_line_error(invoke("bench", "--out", tmp_path, *args), message)
