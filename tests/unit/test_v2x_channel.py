"""The V2X channel: latency in whole frames, independent and bursty loss, the bandwidth cap,
range, and reproducibility by seed."""

import numpy as np
import pytest

from map_sim.v2x.channel import Channel, ChannelConfig


def _run(config, n=20000, size=100, dt=0.1, distance=10.0, seed=0):
    channel = Channel(config, dt, seed)
    return [channel.send(k * dt, size, distance) for k in range(n)]


def test_a_message_arrives_exactly_its_latency_in_frames_later():
    for latency_ms, frames in ((0, 0), (100, 1), (240, 2), (260, 3), (500, 5)):
        out = _run(ChannelConfig(latency_ms=latency_ms), n=5)
        assert [d.arrival_s - d.sent_s for d in out] == pytest.approx([frames * 0.1] * 5)
        assert all(d.received and d.on_air and not d.dropped for d in out)


def test_independent_loss_has_the_asked_rate_and_no_memory():
    out = _run(ChannelConfig(loss=0.3))
    lost = np.array([d.dropped == "lost" for d in out])
    assert lost.mean() == pytest.approx(0.3, abs=0.015)
    after_loss = lost[1:][lost[:-1]].mean()  # P(lost | previous lost) = P(lost) without memory
    assert after_loss == pytest.approx(0.3, abs=0.03)
    assert all(d.arrival_s is None for d in np.array(out)[lost])


def test_bursty_loss_has_the_asked_rate_and_mean_burst_length():
    out = _run(ChannelConfig(loss=0.2, burst=5.0), n=50000)
    lost = np.array([d.dropped == "lost" for d in out])
    assert lost.mean() == pytest.approx(0.2, abs=0.03)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], lost.astype(int), [0]])))
    bursts = edges[1::2] - edges[::2]  # lengths of the runs of losses
    assert bursts.mean() == pytest.approx(5.0, rel=0.1)
    p, r = ChannelConfig(loss=0.2, burst=5.0).gilbert_elliott
    assert (p / (p + r), 1 / r) == pytest.approx((0.2, 5.0))


def test_the_bandwidth_cap_drops_whole_messages_over_the_budget():
    # 1,000 B/s against 300 B every 0.1 s (3,000 B/s). The bucket starts full (one second's
    # worth) and gains 100 B a message: 1000 -> 700, 800 -> 500, 600 -> 300, 400 -> 100, 200
    # is short (dropped), 300 -> 0; then one message in three.
    out = _run(ChannelConfig(bandwidth_bps=1000.0), n=100, size=300)
    kept = [d.on_air for d in out]
    assert kept[:9] == [True, True, True, True, False, True, False, False, True]
    assert all(d.dropped == "bandwidth" and not d.received for d, k in zip(out, kept) if not k)
    sent_bytes = sum(d.size_bytes for d in out if d.on_air)
    assert sent_bytes <= 1000.0 * (9.9 + 1.0)  # the rate plus the initial bucket
    assert sent_bytes == pytest.approx(1000.0 * 9.9 + 1000.0, abs=300)
    assert not any(d.on_air for d in _run(ChannelConfig(bandwidth_bps=100.0), n=5, size=101))  # never fits


def test_out_of_range_is_sent_but_not_received():
    out = _run(ChannelConfig(range_m=50.0), n=3, distance=50.5)
    assert all(d.on_air and d.dropped == "range" and not d.received for d in out)
    assert all(d.received for d in _run(ChannelConfig(range_m=50.0), n=3, distance=50.0))


def test_deliveries_are_reproducible_by_seed_and_differ_across_seeds():
    cfg = ChannelConfig(loss=0.3, burst=3.0, latency_ms=200)
    assert _run(cfg, n=500, seed=4) == _run(cfg, n=500, seed=4)
    assert _run(cfg, n=500, seed=4) != _run(cfg, n=500, seed=5)


@pytest.mark.parametrize(("field", "value", "message"), [
    ("latency_ms", -1.0, "latency_ms must be a finite number >= 0"),
    ("loss", 1.0, r"loss must be in \[0, 1\)"),
    ("burst", 0.5, "burst must be a mean burst length >= 1"),
    ("bandwidth_bps", 0.0, "bandwidth_bps must be a finite number > 0"),
    ("range_m", float("inf"), "range_m must be a finite number > 0"),
])
def test_bad_settings_are_refused_naming_the_field(field, value, message):
    with pytest.raises(ValueError, match=message):
        ChannelConfig(**{field: value})


def test_the_summary_averages_episodes_and_skips_one_without_messages():
    from map_sim.v2x.accounting import v2x_summary

    records = [{"v2x": {"payload": "boxes", "sent_bytes_per_s": 100.0, "received_bytes_per_s": 80.0, "received_fraction": 0.8}},
               {"v2x": {"payload": "boxes", "sent_bytes_per_s": 300.0, "received_bytes_per_s": 120.0, "received_fraction": float("nan")}},
               {"seed": 3}]
    assert v2x_summary(records) == {"v2x": {"payload": "boxes", "episodes": 2, "sent_bytes_per_s": 200.0,
                                            "received_bytes_per_s": 100.0, "received_fraction": 0.8}}
    assert v2x_summary([{"seed": 1}]) == {}


def test_the_latest_arrived_message_is_the_newest_received_by_now():
    from map_sim.v2x.channel import Delivery
    from map_sim.v2x.link import latest_arrived

    # frames 0.1 s apart, 0.2 s latency; frame 2 lost, frame 3 over the cap
    d = [Delivery(0.0, 10, 0.2), Delivery(0.1, 10, 0.3), Delivery(0.2, 10, None, "lost"),
         Delivery(0.3, 10, None, "bandwidth"), Delivery(0.4, 10, 0.6)]
    assert latest_arrived(d, 0.1) is None  # nothing has arrived yet
    assert latest_arrived(d, 0.2) == 0
    assert latest_arrived(d, 0.45) == 1  # 2 and 3 never arrive, 4 not yet
    assert latest_arrived(d, 0.6) == 4
    assert latest_arrived([], 1.0) is None
