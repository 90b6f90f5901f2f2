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


def test_a_window_is_the_rate_since_the_last_one():
    est = PhysicsRate(29)
    freq = np.linspace(1.0, 2.5, 29) * 2 * np.pi
    t_sim, walls = 0.0, []
    for k in range(300):  # 2 s at 1x, then 4 s at 0.25x, sampled every 20 ms of wall
        wall = k * 0.02
        t_sim += 0.02 * (1.0 if wall < 2.0 else 0.25)
        est.add(0.3 * np.sin(freq * t_sim), 0.3 * freq * np.cos(freq * t_sim), int(wall * 1e9))
        if k in (99, 299):
            walls.append(est.take_window())
    assert walls[0] == pytest.approx(1.0, rel=0.05) and walls[1] == pytest.approx(0.25, rel=0.05)
    assert math.isnan(est.take_window())  # nothing new since
    assert est.rate == pytest.approx(0.5, rel=0.05)  # the run: 2 + 1 s of physics in 6 s of wall


def _loop(profile):
    from g1runtime.policy import DEFAULT_POLICY, load_policy
    from g1runtime.runtime.commands import FixedCommand
    from g1runtime.runtime.loop import ControlLoop, LoopConfig
    from g1runtime.transport.base import Role
    from g1runtime.transport.inproc import InprocBus

    return ControlLoop(
        transport=InprocBus().endpoint(Role.CONTROLLER),
        policy=load_policy(DEFAULT_POLICY),
        commands=FixedCommand((0.0, 0.0, 0.0)),
        config=LoopConfig(lockstep=True, robot_profile=profile),
    )


def test_a_simulator_peer_gets_a_rate_and_one_warning_when_slow_the_robot_neither(caplog):
    from g1runtime.runtime.robot_profile import ROBOT, UNITREE_MUJOCO

    assert _loop(ROBOT).physics_rate is None and "physics_rate" not in _loop(ROBOT).summary()
    loop = _loop(UNITREE_MUJOCO)
    assert loop.summary()["physics_rate"] is None  # no motion yet: no clock
    with caplog.at_level("WARNING", logger="g1runtime.runtime.physics_rate"):
        for rate in (math.nan, 0.95, 0.3, 0.2):
            loop.physics_rate.warn_if_slow(rate)
    slow = [r for r in caplog.records if "physics runs at" in r.getMessage()]
    assert len(slow) == 1 and "0.30×" in slow[0].getMessage()
