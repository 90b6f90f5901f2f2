"""PhysicsRate: the simulated time a stream of joint states spans, against the wall time it took."""

from __future__ import annotations

import math

import numpy as np
import pytest

from g1runtime.runtime.physics_rate import PhysicsRate


def _feed(rate: float, *, seconds: float = 4.0, period_s: float = 0.02, amplitude: float = 0.3) -> PhysicsRate:
    """Joints swinging at 1-2.5 Hz in a physics that runs `rate`× real time, sampled every `period_s` of wall."""
    est = PhysicsRate(29)
    freq = np.linspace(1.0, 2.5, 29) * 2 * np.pi
    for k in range(int(seconds / period_s)):
        wall = k * period_s
        t = rate * wall
        est.add(amplitude * np.sin(freq * t), amplitude * freq * np.cos(freq * t), int(wall * 1e9))
    return est


@pytest.mark.parametrize("rate", [1.0, 0.5, 0.3])
def test_the_rate_of_a_swinging_joint_stream_is_measured(rate):
    assert _feed(rate).rate == pytest.approx(rate, rel=0.05)


def test_a_still_robot_or_a_short_stream_says_nothing():
    assert math.isnan(_feed(1.0, amplitude=1e-4).rate)  # no motion: no clock
    assert math.isnan(_feed(1.0, seconds=0.5).rate)  # under a second of moving intervals
    est = PhysicsRate(29)
    est.add(np.zeros(29), np.ones(29), 10)
    est.add(np.ones(29), np.ones(29), 10)  # the same arrival time: no interval
    assert est.wall_s == 0.0
