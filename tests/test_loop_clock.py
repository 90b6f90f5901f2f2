"""Lockstep judges its answer timeout on the loop's injected clock, like every other wait in the loop."""

from __future__ import annotations

import time

from g1runtime.policy import DEFAULT_POLICY, load_policy
from g1runtime.runtime.commands import FixedCommand
from g1runtime.runtime.loop import ControlLoop, LoopConfig
from g1runtime.runtime.state_machine import StateMachineConfig
from g1runtime.transport.base import Role
from g1runtime.transport.inproc import InprocBus
from tests.support.fake_robot import FakeRobot


def test_lockstep_reads_the_injected_clock_on_every_tick():
    calls = {"n": 0}

    def clock() -> float:
        calls["n"] += 1
        return time.monotonic()

    bus = InprocBus()
    robot = FakeRobot(bus)
    loop = ControlLoop(
        transport=bus.endpoint(Role.CONTROLLER),
        policy=load_policy(DEFAULT_POLICY),
        commands=FixedCommand((0, 0, 0)),
        config=LoopConfig(
            lockstep=True,
            lockstep_timeout_s=0.5,
            autostart=True,
            duration_s=1.0,
            state_machine=StateMachineConfig(ramp_s=0.5, blend_s=0.1, stop_hold_s=0.1, damping_exit_s=0.1),
        ),
        clock=clock,
    )
    robot.publish()
    loop.run()
    assert loop.ticks > 20 and loop.summary()["final_state"] == "EXIT"
    # _wait_first_state takes a handful of readings; each lockstep answer wait takes at least two.
    assert calls["n"] >= 2 * (loop.ticks - 1)
