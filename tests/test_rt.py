"""Real-time aids: deadline waits with a spin, their options, and the stall monitor (fake clocks)."""

from __future__ import annotations

import threading

import pytest

from g1runtime.system import rt


class FakeTime:
    """A clock that only moves when slept on; `sleep(0)` (a spin turn) moves it by `turn_s`."""

    def __init__(self, turn_s: float = 1e-5):
        self.t, self.turn_s = 0.0, turn_s
        self.sleeps: list[float] = []

    def clock(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.sleeps.append(s)
        self.t += s if s > 0 else self.turn_s


def test_sleep_until_sleeps_to_the_spin_window_then_spins_to_the_deadline():
    ft = FakeTime()
    rt.sleep_until(0.010, spin_s=0.0005, clock=ft.clock, sleep=ft.sleep)
    assert ft.sleeps[0] == pytest.approx(0.0095)
    assert all(s == 0.0 for s in ft.sleeps[1:]) and len(ft.sleeps) > 10  # yielding turns, no sleeps
    assert 0.010 <= ft.t < 0.010 + 2e-5


def test_sleep_until_without_spin_is_one_sleep_and_a_past_deadline_returns_at_once():
    ft = FakeTime()
    rt.sleep_until(0.004, spin_s=0.0, clock=ft.clock, sleep=ft.sleep)
    assert ft.sleeps == [pytest.approx(0.004)]
    rt.sleep_until(0.001, spin_s=0.0005, clock=ft.clock, sleep=ft.sleep)
    assert len(ft.sleeps) == 1


@pytest.mark.parametrize(
    "kw, message",
    [
        ({"spin_s": 0.01}, r"spin_s 0.01 must be in \[0, 5 ms\]"),
        ({"rehearse_s": -1e-3}, r"rehearse_s -0.001 must be in \[0, 10 ms\]"),
        ({"cpus": ()}, r"must be a non-empty tuple of CPU indices"),
        ({"cpus": (4096,)}, r"are not all available to this process; available: \["),
        ({"fifo_priority": 0}, r"fifo_priority 0 must be in 1..99"),
    ],
)
def test_realtime_config_refuses_bad_values_with_the_reason(kw, message):
    with pytest.raises(ValueError, match=message):
        rt.RealtimeConfig(**kw)


def test_apply_of_the_defaults_changes_nothing():
    assert rt.apply(rt.RealtimeConfig()) == []


def test_stall_monitor_counts_only_overshoots_beyond_the_threshold():
    ft = FakeTime()
    lock = threading.Lock()
    overshoots = iter([0.0001, 0.0002, 0.050, 0.0001, 0.030])
    stop = threading.Event()

    def sleep(s: float) -> None:
        with lock:
            over = next(overshoots, None)
            if over is None:
                stop.set()
                over = 0.0
            ft.t += s + over
        if stop.is_set():
            monitor._stop.set()

    monitor = rt.StallMonitor(tick_s=0.001, stall_s=0.020, clock=ft.clock, sleep=sleep)
    with monitor:
        stop.wait(5.0)
    summary = monitor.summary()
    assert summary["stalls"] == 2
    assert summary["largest_stall_ms"] == pytest.approx(50.0)
    assert summary["stall_share_pct"] == pytest.approx(100 * 0.080 / ft.t, rel=1e-3)


def test_g1run_runs_with_rehearsal_and_spin_by_default_and_takes_the_options():
    from g1runtime.cli.run import parse_args

    loop = parse_args(["--backend", "mujoco"]).loop
    assert loop.realtime == rt.RealtimeConfig(spin_s=0.0005, rehearse_s=0.001)
    loop = parse_args(["--spin-us", "0", "--rehearse-us", "0", "--cpus", "0"]).loop
    assert loop.realtime == rt.RealtimeConfig(cpus=(0,))


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--cpus", "x"], "--cpus: 'x': expected CPU indices such as 3 or 2,3"),
        (["--cpus", "4096"], "--cpus: cpus (4096,) are not all available to this process"),
        (["--spin-us", "9000"], "--spin-us"),
    ],
)
def test_g1run_refuses_bad_real_time_options_in_one_line(argv, message, capsys):
    from g1runtime.cli.run import parse_args

    with pytest.raises(SystemExit) as exit_info:
        parse_args(argv)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
