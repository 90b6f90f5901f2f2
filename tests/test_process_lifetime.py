"""No orphans: every process the project starts ends with its parent, however the parent ends.

Checked by PID (/proc), on real processes: `spawn`'s own mechanisms against a parent killed with
SIGKILL, then g1run (mirror, supervisor), the soak tool and g1sim under SIGKILL, SIGTERM and SIGINT.
The bounds (2 s after a kill, 5 s for the soak tool's stop) are the issue's; what they bound takes
a fraction of that here, so a VM stall cannot fail them.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from tests.support.loopback import fresh_domain
from tests.support.process_tree import alive, cmdline, cpu_s, descendants, kill_all, wait_gone

ROOT = Path(__file__).resolve().parent.parent
PY = sys.executable
ENV = dict(os.environ, PYTHONPATH=str(ROOT))

PYTHON_CHILD = (
    "from g1runtime.system.process import watch_lifeline; import time; assert watch_lifeline(); time.sleep(120)"
)

PARENT = textwrap.dedent(f"""
    import sys, threading, time
    from g1runtime.system.process import spawn
    py = sys.executable
    kids = [spawn(["sleep", "120"]),                       # not ours: PDEATHSIG alone
            spawn([py, "-c", {PYTHON_CHILD!r}])]            # ours: PDEATHSIG and the lifeline
    t = threading.Thread(target=lambda: kids.append(spawn([py, "-c", {PYTHON_CHILD!r}])))
    t.start(); t.join()                                    # its thread is gone: only the lifeline holds it
    print(" ".join(str(k.pid) for k in kids), flush=True)
    time.sleep(120)
""")


def test_spawned_children_end_with_a_parent_killed_by_sigkill():
    parent = subprocess.Popen([PY, "-c", PARENT], stdout=subprocess.PIPE, text=True, env=ENV)
    pids: list[int] = []
    try:
        pids = [int(p) for p in parent.stdout.readline().split()]
        assert len(pids) == 3
        time.sleep(1.0)  # the children are up; the spawning thread ended long ago
        assert all(alive(p) for p in pids), "a child died with the thread that spawned it"
        parent.kill()
        parent.wait()
        assert wait_gone(pids, 2.0) == []
    finally:
        parent.kill()
        kill_all(pids)


def test_stop_process_stops_a_stopped_child_without_waiting_for_the_timeout():
    from g1runtime.system.process import spawn, stop_process

    child = spawn(
        [PY, "-c", "import signal, time; signal.signal(signal.SIGINT, lambda *a: exit(3)); time.sleep(60)"], env=ENV
    )
    try:
        time.sleep(0.5)
        os.kill(child.pid, signal.SIGSTOP)
        assert stop_process(child, timeout_s=30.0) == 3  # handled its SIGINT: it was continued
    finally:
        kill_all([child.pid])


def _start_g1run(*extra: str, summary: Path | None = None) -> subprocess.Popen:
    args = [
        PY,
        "-m",
        "g1runtime.cli.run",
        "--headless",
        "--autostart",
        "--stale-periods",
        "15",
        "--domain",
        str(fresh_domain()),
        *extra,
    ]
    if summary is not None:
        args += ["--summary", str(summary)]
    return subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=ENV)


def _wait_line(proc: subprocess.Popen, needle: str, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            raise AssertionError(f"exited (rc {proc.poll()}) before printing {needle!r}")
        if needle in line:
            return
    raise AssertionError(f"no {needle!r} within {timeout_s} s")


def _drain(proc: subprocess.Popen) -> None:
    import threading

    threading.Thread(target=proc.stderr.read, daemon=True).start()  # a full pipe must not block it


def test_g1run_killed_by_sigkill_leaves_no_process_behind():
    """Mirror, supervisor and the Rerun viewer (web: there is no display here)."""
    proc = _start_g1run("--supervisor-damping-s", "0.5", "--rerun", "live:web")
    kids: list[int] = []
    try:
        _wait_line(proc, "-> POLICY")
        _drain(proc)
        kids = descendants(proc.pid)
        names = " | ".join(cmdline(k) for k in kids)
        assert "g1runtime.cli.sim" in names and "g1runtime.backends.supervisor" in names, names
        assert "rerun" in names and "--serve-web" in names, names
        proc.kill()
        proc.wait()
        # The mirror at once; the supervisor after its damping window (0.5 s here).
        assert wait_gone(kids, 2.0 + 0.5) == [], [cmdline(k) for k in kids if alive(k)]
    finally:
        proc.kill()
        kill_all(kids)


def test_g1eval_killed_by_sigkill_takes_its_workers_with_it(tmp_path):
    proc = subprocess.Popen(
        [PY, "-m", "g1runtime.cli.eval", "--protocol", "random", "--n", "16", "--workers", "2", "--out", str(tmp_path)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=ENV,
    )
    kids: list[int] = []
    try:
        deadline = time.monotonic() + 90
        # Until both workers are inside their rollouts (past start-up, where the initializer runs).
        while len([k for k in descendants(proc.pid) if "spawn_main" in cmdline(k) and cpu_s(k) > 3.0]) < 2:
            assert time.monotonic() < deadline and proc.poll() is None, "no busy workers"
            time.sleep(0.1)
        kids = descendants(proc.pid)
        proc.kill()
        proc.wait()
        assert wait_gone(kids, 2.0) == [], [cmdline(k) for k in kids if alive(k)]
    finally:
        proc.kill()
        kill_all(kids)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_g1run_stops_cleanly_on_a_signal_and_its_children_with_it(tmp_path, sig):
    summary = tmp_path / "s.json"
    proc = _start_g1run(summary=summary)
    kids: list[int] = []
    try:
        _wait_line(proc, "-> POLICY")
        _drain(proc)
        kids = descendants(proc.pid)
        assert kids
        proc.send_signal(sig)
        assert proc.wait(timeout=30) == 0
        assert wait_gone(kids, 2.0) == []
    finally:
        proc.kill()
        kill_all(kids)
    s = json.loads(summary.read_text())
    assert s["final_state"] == "EXIT" and s["faults"] == []
    assert any(t["reason"] == sig.name for t in s["transitions"])


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_g1sim_stops_cleanly_on_a_signal(sig):
    proc = subprocess.Popen(
        [PY, "-m", "g1runtime.cli.sim", "--headless", "--domain", str(fresh_domain())],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(ENV, PYTHONFAULTHANDLER="1"),  # SIGABRT dumps every thread's stack: where a stop hangs
    )
    tail: list[str] = []
    try:
        _wait_line(proc, "mirror started")
        threading.Thread(target=lambda: tail.extend(proc.stderr), daemon=True).start()
        proc.send_signal(sig)
        try:
            status = proc.wait(timeout=15)
        except subprocess.TimeoutExpired:  # once under a loaded fresh-clone run; not reproduced since
            proc.send_signal(signal.SIGABRT)
            proc.wait(timeout=10)
            pytest.fail("g1sim did not stop within 15 s of " + sig.name + "; its threads:\n" + "".join(tail[-120:]))
        assert status == 0, "".join(tail[-40:])
    finally:
        proc.kill()


def test_soak_interrupted_while_damping_ends_promptly_with_its_mirror():
    """The soak tool's loop in DAMPING (its mirror frozen with SIGSTOP → stale state), then SIGINT."""
    proc = subprocess.Popen(
        [PY, "tools/soak.py", "--minutes", "2", "--report-s", "0.5"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env=ENV,
    )
    kids: list[int] = []
    try:
        deadline = time.monotonic() + 90
        state = ""
        while state != "POLICY" and time.monotonic() < deadline:
            state = json.loads(proc.stdout.readline() or '{"state": "ended"}')["state"]
            assert state != "ended"
        kids = descendants(proc.pid)
        mirror = next(k for k in kids if "g1runtime.cli.sim" in cmdline(k))
        os.kill(mirror, signal.SIGSTOP)
        while state != "DAMPING" and time.monotonic() < deadline:
            state = json.loads(proc.stdout.readline() or '{"state": "ended"}')["state"]
            assert state != "ended"
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=5.0)
        assert wait_gone(kids, 2.0) == []
    finally:
        proc.kill()
        kill_all(kids)
