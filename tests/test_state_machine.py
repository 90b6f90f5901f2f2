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
    assert sm.handle(Event.EXIT, 5.0, "duration") and sm.state is State.SETTLE  # the policy drives on
    assert not sm.update(100.0) and sm.state is State.SETTLE  # only the loop's judgement ends a settle
    assert sm.settled(100.0, "at rest") and sm.state is State.HOLD
    assert not sm.handle(Event.ENGAGE, 100.6)  # the run is ending: no re-engage
    assert sm.update(101.0) and sm.state is State.DAMPING
    assert sm.update(102.0) and sm.state is State.EXIT
    assert [t.target for t in sm.transitions] == [
        State.RAMP,
        State.HOLD,
        State.POLICY,
        State.SETTLE,
        State.HOLD,
        State.DAMPING,
        State.EXIT,
    ]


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


def _driven(t: float = 3.0) -> StateMachine:
    sm = StateMachine(CFG)
    sm.handle(Event.START, 0.0)
    sm.update(2.0)
    sm.handle(Event.ENGAGE, t)
    assert sm.state is State.POLICY
    return sm


def test_disengage_settles_then_holds_and_can_reengage():
    sm = _driven()
    assert sm.handle(Event.DISENGAGE, 4.0) and sm.state is State.SETTLE
    assert sm.settled(5.0, "at rest") and sm.state is State.HOLD
    assert not sm.update(50.0)  # no exit asked: the hold stays
    assert sm.handle(Event.ENGAGE, 50.0) and sm.state is State.POLICY


def test_a_second_stop_or_a_fault_during_a_settle_cuts_to_damping():
    sm = _driven()
    sm.handle(Event.DISENGAGE, 4.0, "remote B")
    assert sm.handle(Event.DISENGAGE, 4.5, "remote B") and sm.state is State.DAMPING
    assert sm.transitions[-1].reason == "remote B during the settle: cut"
    for cut in (Event.FAULT, Event.ESTOP):
        sm = _driven()
        sm.handle(Event.EXIT, 4.0)
        assert sm.handle(cut, 4.1) and sm.state is State.DAMPING
        assert sm.update(5.1) and sm.state is State.EXIT  # the exit asked before the cut still ends the run


def test_an_exit_in_a_hold_starts_a_fresh_hold_toward_the_exit_posture_then_damps_after_stop_hold_s():
    sm = _driven()
    sm.handle(Event.DISENGAGE, 4.0)
    sm.settled(5.0, "at rest")
    assert sm.handle(Event.EXIT, 5.02, "key q") and sm.state is State.HOLD
    assert sm.transitions[-1].source is State.HOLD and "exit posture" in sm.transitions[-1].reason
    assert not sm.handle(Event.EXIT, 5.5, "key q")  # asked again: the same hold, not a longer one
    assert not sm.update(5.02 + CFG.stop_hold_s - 0.01) and sm.update(5.02 + CFG.stop_hold_s)
    assert sm.state is State.DAMPING and sm.transitions[-1].reason == "orderly stop"


def test_a_hold_entered_from_a_settle_after_an_exit_damps_after_stop_hold_s():
    sm = _driven()
    sm.handle(Event.EXIT, 4.0, "end of --duration")
    assert sm.settled(5.0, "at rest") and sm.state is State.HOLD
    assert not sm.handle(Event.EXIT, 5.02, "SIGTERM")  # the exit hold is already the right one
    assert not sm.update(5.0 + CFG.stop_hold_s - 0.01) and sm.update(5.0 + CFG.stop_hold_s)
    assert sm.state is State.DAMPING
    with pytest.raises(ValueError, match="stop_hold_s .* must be >= blend_s"):
        StateMachineConfig(blend_s=0.5, stop_hold_s=0.2)


def test_an_exit_during_a_settle_lets_it_finish_and_ends_the_run():
    sm = _driven()
    sm.handle(Event.DISENGAGE, 4.0, "remote B")
    assert not sm.handle(Event.EXIT, 4.2, "duration") and sm.state is State.SETTLE
    assert sm.settled(5.0, "at rest") and sm.update(6.0) and sm.state is State.DAMPING


def test_a_settle_carries_on_the_policy_blend_in():
    sm = _driven(3.0)
    sm.handle(Event.EXIT, 3.1)  # 0.1 s into a 0.5 s blend-in
    assert sm.progress(3.1) == pytest.approx(smoothstep(0.2))
    assert sm.progress(4.0) == 1.0
    assert not StateMachine(CFG).settled(0.0, "not settling")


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
