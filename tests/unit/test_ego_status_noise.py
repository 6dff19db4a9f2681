"""Corrupted ego status: identity by default, noise and bias with known draws, stale frames
on a drop, the same draws at every level, and refusals of bad settings."""

import dataclasses

import numpy as np
import pytest

from map_sim.observe.ego_status_noise import EgoStatusChannel, EgoStatusPerturbation
from map_sim.types import COMMAND_FORWARD, COMMAND_LEFT, CanBus

BUS = CanBus(speed=5.0, accel_lon=0.5, accel_lat=-0.2, yaw_rate=0.1, heading=1.0, command=COMMAND_FORWARD, dt=0.1)


def test_no_perturbation_is_the_identity_and_draws_nothing():
    channel = EgoStatusChannel(EgoStatusPerturbation(), seed=3)
    assert channel(BUS) is BUS
    assert channel._rng.random() == np.random.default_rng([3, 0xCA9B]).random()  # the generator untouched


def test_noise_and_bias_are_the_seeded_draws_scaled():
    p = EgoStatusPerturbation(speed_noise=2.0, accel_noise=0.5, yaw_rate_noise=0.1, speed_bias=1.0)
    rng = np.random.default_rng([7, 0xCA9B])
    rng.random()  # the drop draw, made at every call
    z = rng.normal(size=4)
    out = EgoStatusChannel(p, seed=7)(BUS)
    assert out.speed == pytest.approx(max(0.0, 5.0 + 1.0 + 2.0 * z[0]))
    assert (out.accel_lon, out.accel_lat, out.yaw_rate) == pytest.approx((0.5 + 0.5 * z[1], -0.2 + 0.5 * z[2], 0.1 + 0.1 * z[3]))
    assert (out.heading, out.command, out.dt) == (BUS.heading, BUS.command, BUS.dt)


def test_a_negative_bias_never_makes_speed_negative():
    assert EgoStatusChannel(EgoStatusPerturbation(speed_bias=-10.0), 0)(BUS).speed == 0.0


def test_a_dropped_frame_repeats_the_last_delivered_one_with_the_current_command():
    channel = EgoStatusChannel(EgoStatusPerturbation(drop=0.999999), seed=0)
    first = channel(BUS)  # never dropped: nothing to repeat
    assert first == BUS
    later = dataclasses.replace(BUS, speed=9.0, yaw_rate=-0.3, command=COMMAND_LEFT)
    assert channel(later) == dataclasses.replace(BUS, command=COMMAND_LEFT)


def test_every_level_sees_the_same_draws():
    """On one seed, speed noise 3 deviates exactly 3 times as far as noise 1 at every call,
    and the same calls are dropped whatever the noise."""
    buses = [dataclasses.replace(BUS, speed=20.0 + k) for k in range(8)]

    def run(**settings):
        channel = EgoStatusChannel(EgoStatusPerturbation(**settings), seed=5)
        return [channel(bus).speed for bus in buses]

    one, three = run(speed_noise=1.0), run(speed_noise=3.0)
    assert np.allclose(np.subtract(three, [b.speed for b in buses]), 3 * np.subtract(one, [b.speed for b in buses]))
    stale = lambda speeds: [x == y for x, y in zip(speeds, speeds[1:])]  # noqa: E731
    assert any(stale(run(speed_noise=1.0, drop=0.5))) and stale(run(speed_noise=1.0, drop=0.5)) == stale(run(speed_noise=3.0, drop=0.5))


@pytest.mark.parametrize(("field", "value", "message"), [
    ("speed_noise", -1.0, "speed_noise must be a finite number >= 0"),
    ("accel_noise", float("inf"), "accel_noise must be a finite number >= 0"),
    ("speed_bias", float("nan"), "speed_bias must be finite"),
    ("drop", 1.0, r"drop must be in \[0, 1\)"),
])
def test_bad_settings_are_refused(field, value, message):
    with pytest.raises(ValueError, match=message):
        EgoStatusPerturbation(**{field: value})
