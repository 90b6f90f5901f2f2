"""State machine transitions and the deadline schedule, on a fake time base."""

from __future__ import annotations

import pytest

from g1runtime.runtime.cycle import DeadlineSchedule
from g1runtime.runtime.state_machine import Event, State, StateMachine, StateMachineConfig, smoothstep

CFG = StateMachineConfig(ramp_s=2.0, blend_s=0.5, stop_hold_s=1.0, damping_exit_s=1.0)


def test_full_session():
    sm = StateMachine(CFG)
    assert sm.handle(Event.START, 0.0)
    assert not sm.update(1.9) and sm.state is State.RAMP
    assert sm.update(2.0) and sm.state is State.HOLD
    assert not sm.handle(Event.ENGAGE, 2.1)  # the hold blend has not settled yet
    assert sm.handle(Event.ENGAGE, 2.6) and sm.state is State.POLICY
    assert sm.handle(Event.STOP, 5.0) and sm.state is State.HOLD
    assert not sm.handle(Event.ENGAGE, 5.6)  # stopping: no re-engage
    assert sm.update(6.0) and sm.state is State.DAMPING
    assert sm.update(7.0) and sm.state is State.EXIT
    assert [t.target for t in sm.transitions] == [State.RAMP, State.HOLD, State.POLICY, State.HOLD, State.DAMPING, State.EXIT]


def test_fault_from_any_state_damps_and_waits_for_exit():
    for reach in (State.PASSIVE, State.RAMP, State.HOLD, State.POLICY):
        sm = StateMachine(CFG)
        t = 0.0
        if reach is not State.PASSIVE:
            sm.handle(Event.START, t)
        if reach in (State.HOLD, State.POLICY):
            sm.update(t := 2.0)
        if reach is State.POLICY:
            sm.handle(Event.ENGAGE, t := 3.0)
        assert sm.state is reach
        assert sm.handle(Event.FAULT, t + 0.1, "tilt")
        assert sm.state is State.DAMPING
        assert not sm.update(t + 100.0)  # damping holds until exit is asked for
        assert not sm.handle(Event.START, t + 100.0) and not sm.handle(Event.ENGAGE, t + 100.0)
        sm.handle(Event.EXIT, t + 100.0)
        assert sm.update(t + 100.0) and sm.state is State.EXIT  # damped long enough already


def test_exit_soon_after_a_fault_still_damps_for_the_minimum_time():
    sm = StateMachine(CFG)
    sm.handle(Event.FAULT, 1.0)
    sm.handle(Event.EXIT, 1.2)
    assert not sm.update(1.5)
    assert sm.update(2.0) and sm.state is State.EXIT


def test_disengage_returns_to_hold_and_can_reengage():
    sm = StateMachine(CFG)
    sm.handle(Event.START, 0.0)
    sm.update(2.0)
    sm.handle(Event.ENGAGE, 3.0)
    assert sm.handle(Event.DISENGAGE, 4.0) and sm.state is State.HOLD
    assert sm.handle(Event.ENGAGE, 4.6) and sm.state is State.POLICY


def test_progress_is_a_smoothstep():
    assert smoothstep(0.0) == 0.0 and smoothstep(1.0) == 1.0 and smoothstep(0.5) == 0.5
    sm = StateMachine(CFG)
    sm.handle(Event.START, 0.0)
    assert sm.progress(1.0) == pytest.approx(0.5) and sm.progress(5.0) == 1.0


def test_config_validation():
    with pytest.raises(ValueError, match="ramp_s below 0.5"):
        StateMachineConfig(ramp_s=0.1)


def test_deadlines_skip_missed_ticks_without_bursts():
    d = DeadlineSchedule(period_s=0.02, t0=10.0)
    assert d.advance(10.001) == 0 and d.deadline == pytest.approx(10.02)
    assert d.advance(10.0205) == 0 and d.deadline == pytest.approx(10.04)  # late but in time for the next
    skipped = d.advance(10.19)  # a 150 ms stall
    assert skipped == 7 and d.deadline == pytest.approx(10.20) and d.missed == 7


def test_stats_ring_keeps_constant_memory_and_the_true_max():
    from g1runtime.runtime.cycle import Stats

    s = Stats(capacity=100)
    for k in range(1000):
        s.add(1e-6 * (k % 10))
    s.add(0.5)  # one outlier: counted in max even after it leaves the percentile window
    for _ in range(200):
        s.add(1e-6)
    out = s.summary_us()
    assert len(s) == 1201 and out["max"] == 500000.0 and out["p99"] == 1.0
    assert Stats().summary_us() == {"p50": None, "p99": None, "max": None}
