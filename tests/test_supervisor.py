"""The controller-death supervisor on real DDS over loopback, watched by a separate reader on
rt/lowcmd: g1run killed with SIGKILL or frozen in POLICY → damping on the wire (kp 0, the
configured kd, q/dq/τ 0, the live mode_machine, valid CRC) for the window; an orderly end → it
stands down and sends nothing. How soon damping follows the kill is printed (`-s`), not asserted.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from firmware_msgs.codec import decode_lowcmd
from g1runtime.backends import SupervisorConfig
from g1runtime.transport import Role, Topic, open_transport
from tests.support.loopback import fresh_domain
from tests.support.process_tree import cmdline, descendants, kill_all, wait_gone

PY = sys.executable
WINDOW_S = 0.6


class LowCmdReader:
    """A separate robot-side reader on rt/lowcmd: (receive time, decoded record) of every sample."""

    def __init__(self, domain: int):
        self.endpoint = open_transport("dds", Role.TAP, iface="lo", domain=domain)
        self.samples: list[tuple[float, object]] = []
        self.endpoint.add_listener(Topic.LOWCMD, lambda s: self.samples.append((time.monotonic(), s.data)))

    def decoded_after(self, t: float):
        return [(ts, decode_lowcmd(d)) for ts, d in list(self.samples) if ts > t]

    def close(self) -> None:
        self.endpoint.close()


def _start(domain: int, *extra: str) -> tuple[subprocess.Popen, list[str]]:
    proc = subprocess.Popen(
        [
            PY,
            "-m",
            "g1runtime.cli.run",
            "--headless",
            "--autostart",
            "--stale-periods",
            "15",
            "--ramp-s",
            "1",
            "--domain",
            str(domain),
            "--supervisor-damping-s",
            str(WINDOW_S),
            *extra,
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    log: list[str] = []
    for line in proc.stderr:
        log.append(line)
        if "-> POLICY" in line:
            break
    else:
        raise AssertionError(f"g1run ended (rc {proc.wait()}) before POLICY:\n{''.join(log)[-3000:]}")
    threading.Thread(target=lambda: log.extend(proc.stderr), daemon=True).start()
    return proc, log


def _is_damping(rec, kd: float = SupervisorConfig().damping_kd) -> bool:
    m = rec["motor_cmd"]
    return (
        rec.crc_ok
        and not m["kp"][:29].any()
        and np.all(m["kd"][:29] == np.float32(kd))
        and not m["q"].any()
        and not m["dq"].any()
        and not m["tau"].any()
        and rec["mode_machine"] == 5
    )


def test_sigkill_of_g1run_in_policy_is_followed_by_damping_from_the_supervisor():
    domain = fresh_domain()
    reader = LowCmdReader(domain)
    kids: list[int] = []
    try:
        proc, log = _start(domain)
        kids = descendants(proc.pid)
        supervisor = next(k for k in kids if "supervisor_process" in cmdline(k))
        time.sleep(0.5)
        stiff_before = [r for _, r in reader.decoded_after(time.monotonic() - 0.2)]
        assert stiff_before and all(r["motor_cmd"]["kp"][:29].any() for r in stiff_before)  # the policy drives
        t_kill = time.monotonic()
        proc.kill()
        proc.wait()
        assert wait_gone([supervisor], WINDOW_S + 2.0) == []  # it ends by itself after its window
        after = reader.decoded_after(t_kill)
    finally:
        reader.close()
        kill_all(kids)
    damping = [(t, r) for t, r in after if _is_damping(r)]
    assert damping, "no damping after the kill"
    first = damping[0][0]
    assert all(_is_damping(r) for t, r in after if t >= first)  # nothing stiff once damping began
    span = damping[-1][0] - first
    # A stream over the window, not one frame (the reader is keep-last-1 and may be woken late, so
    # it counts fewer than the 500 Hz sent on a loaded machine).
    assert len(damping) >= 0.1 * 500 * WINDOW_S and span >= 0.5 * WINDOW_S
    print(
        f"\nsupervisor: first damping frame {1e3 * (first - t_kill):.1f} ms after SIGKILL of g1run; "
        f"{len(damping)} damping frames over {span:.2f} s"
    )


def test_a_frozen_loop_is_killed_and_taken_over():
    domain = fresh_domain()
    reader = LowCmdReader(domain)
    kids: list[int] = []
    try:
        proc, log = _start(domain)
        kids = descendants(proc.pid)
        t_stop = time.monotonic()
        os.kill(proc.pid, signal.SIGSTOP)  # hung: alive, silent
        time.sleep(SupervisorConfig().lapse_s + WINDOW_S + 0.5)
        during = reader.decoded_after(t_stop)
        os.kill(proc.pid, signal.SIGCONT)  # too late: the supervisor killed it
        status = proc.wait(timeout=30)
        after = reader.decoded_after(t_stop)
    finally:
        reader.close()
        kill_all([proc.pid, *kids])
    text = "".join(log)
    assert "TAKING OVER" in text and "hung" in text, text[-3000:]
    assert any(_is_damping(r) for _, r in during)
    first = next(t for t, r in after if _is_damping(r))
    assert not any(r["motor_cmd"]["kp"][:29].any() for t, r in after if t > first)
    assert status == -signal.SIGKILL and "killing g1run" in text


def test_an_orderly_end_stands_the_supervisor_down(tmp_path):
    domain = fresh_domain()
    reader = LowCmdReader(domain)
    try:
        proc, log = _start(domain, "--duration", "3")
        kids = descendants(proc.pid)
        assert proc.wait(timeout=60) == 0
        t_end = time.monotonic()
        assert wait_gone(kids, 2.0) == []
        time.sleep(0.3)
        late = reader.decoded_after(t_end)
    finally:
        reader.close()
    assert "TAKING OVER" not in "".join(log)
    assert late == []


@pytest.mark.parametrize(
    "bad, match",
    [({"damping_s": 0.0}, "damping_s"), ({"lapse_s": 10.0}, "lapse_s"), ({"damping_kd": 0.0}, "damping_kd")],
)
def test_supervisor_config_is_checked(bad, match):
    with pytest.raises(ValueError, match=match):
        SupervisorConfig(**bad)
