"""Child processes of the project's CLIs: started so that they end with their parent, stopped cleanly.

Every process the project starts goes through `spawn`; none outlives the process that started it,
however that one ends (`kill -9` included). Two mechanisms, because neither is enough alone:

- **PR_SET_PDEATHSIG** (Linux, `prctl` through ctypes in the child between fork and exec): the
  kernel sends the child SIGTERM when its parent dies. It works for any program (the Rerun viewer
  binary too) and costs nothing, but it fires on the death of the parent *thread* that forked, not
  of the parent process — a child spawned from a short-lived worker thread would be killed when that
  thread returns. So `spawn` sets it only when called from the main thread. It does not exist off
  Linux, and the check after it (`getppid()` still the parent) closes the race with a parent that
  died before the `prctl`.
- **A lifeline pipe**: `spawn` hands the child the read end of a pipe whose write end only the
  parent holds (non-inheritable, never written). When the parent process dies — every thread, any
  cause — the kernel closes it and the child's read returns EOF. Our own Python children call
  `watch_lifeline()` at start: on EOF they SIGTERM themselves (their clean-stop path) and exit hard
  after a grace period. This covers spawns from non-main threads, non-Linux hosts, and processes
  that must outlive the parent briefly: the controller-death supervisor sets no PDEATHSIG (it must
  damp the robot *after* g1run died) and reads its heartbeat pipe, whose EOF is its trigger.

Children get a process group of their own (`start_new_session`): a Ctrl-C in the terminal reaches
the CLI, which damps first and then stops its children in order; `stop_process` signals the child's
whole group, so anything the child started goes too.
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable

log = logging.getLogger(__name__)

LIFELINE_ENV = "G1RUNTIME_LIFELINE_FD"
"""Environment variable naming the child's end of its lifeline pipe (a file descriptor number)."""
PARENT_ENV = "G1RUNTIME_PARENT_PID"
"""Environment variable with the parent's pid (a child checks it against `getppid()`)."""

_PR_SET_PDEATHSIG = 1


def _load_prctl():
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        prctl = libc.prctl
    except (OSError, AttributeError):
        return None
    prctl.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong]
    prctl.restype = ctypes.c_int
    return prctl


_PRCTL = _load_prctl()  # resolved here, never in a forked child


def set_parent_death_signal(sig: int = signal.SIGTERM, *, parent_pid: int | None = None) -> bool:
    """Ask the kernel to send `sig` to this process when its parent (thread) dies; Linux only.

    With `parent_pid`, a parent that already died (we were re-parented) ends this process now.
    Returns whether PDEATHSIG is set.
    """
    if _PRCTL is None:
        return False
    ok = _PRCTL(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    if parent_pid is not None and os.getppid() != parent_pid:
        os._exit(1)
    return ok


def die_with_parent(parent_pid: int) -> None:
    """SIGTERM when the parent `parent_pid` dies (a `multiprocessing` initializer; Linux only)."""
    set_parent_death_signal(signal.SIGTERM, parent_pid=parent_pid)


def _child_setup(parent_pid: int, pdeathsig: bool, nice: int | None) -> Callable[[], None]:
    """The preexec function: one prctl through the pre-resolved pointer, an optional nice; nothing
    that imports, logs or takes a lock (the parent has other threads when it forks)."""

    def setup() -> None:
        if pdeathsig and _PRCTL is not None:
            _PRCTL(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
            if os.getppid() != parent_pid:
                os._exit(1)
        if nice is not None:
            try:
                os.nice(nice)
            except OSError:
                pass  # an ordinary user keeps the default priority

    return setup


class Child(subprocess.Popen):
    """A `Popen` started by `spawn`: it holds the lifeline's write end until it is stopped."""

    lifeline_fd: int | None = None

    def release_lifeline(self) -> None:
        """Close our end of the lifeline: the child sees EOF (as if we had died)."""
        fd, self.lifeline_fd = self.lifeline_fd, None
        if fd is not None:
            os.close(fd)

    def wait(self, timeout: float | None = None) -> int:
        status = super().wait(timeout)
        self.release_lifeline()
        return status


def spawn(
    cmd: list[str],
    *,
    die_with_parent: bool = True,
    nice: int | None = None,
    env: dict[str, str] | None = None,
    pass_fds: tuple[int, ...] = (),
    **popen_kwargs,
) -> Child:
    """Start `cmd` in its own process group so that it ends with this process.

    `die_with_parent=False` only for a child that watches its own pipe and must outlive us for a
    bounded time (the supervisor); it still gets a lifeline. `nice` lowers (or, where allowed,
    raises) the child's priority. Other keyword arguments go to `subprocess.Popen`.
    """
    if "preexec_fn" in popen_kwargs or "start_new_session" in popen_kwargs:
        raise ValueError("spawn() sets preexec_fn and start_new_session itself")
    read_fd, write_fd = os.pipe()  # both non-inheritable; the child gets read_fd via pass_fds
    child_env = dict(os.environ if env is None else env)
    child_env[LIFELINE_ENV] = str(read_fd)
    child_env[PARENT_ENV] = str(os.getpid())
    main_thread = threading.current_thread() is threading.main_thread()
    try:
        proc = Child(
            cmd,
            env=child_env,
            pass_fds=(*pass_fds, read_fd),
            start_new_session=True,
            preexec_fn=_child_setup(os.getpid(), die_with_parent and main_thread, nice),
            **popen_kwargs,
        )
    except BaseException:
        os.close(write_fd)
        raise
    finally:
        os.close(read_fd)
    proc.lifeline_fd = write_fd
    return proc


def watch_lifeline(*, grace_s: float = 5.0, on_eof: Callable[[], None] | None = None) -> bool:
    """In a child started by `spawn`: end this process when the parent dies.

    Sets PDEATHSIG too (a child started from a non-main thread has none from `spawn`, but its own
    parent is what it watches here, so the thread caveat no longer matters once the pipe is
    watched). On EOF it calls `on_eof` (default: SIGTERM to itself, the clean-stop path of our
    CLIs) and, if the process is still alive `grace_s` later, exits with status 1. Returns whether
    a lifeline was found (False when not started by `spawn`).
    """
    fd_text = os.environ.pop(LIFELINE_ENV, None)
    parent = os.environ.pop(PARENT_ENV, None)
    if fd_text is None:
        return False
    fd = int(fd_text)
    if parent is not None and os.getppid() != int(parent):
        os._exit(1)  # the parent died before we got here

    def watch() -> None:
        try:
            while os.read(fd, 4096):
                pass
        except OSError:
            pass
        log.warning("parent process %s is gone: stopping", parent)
        (on_eof or (lambda: os.kill(os.getpid(), signal.SIGTERM)))()
        time.sleep(grace_s)
        os._exit(1)

    threading.Thread(target=watch, name="lifeline", daemon=True).start()
    return True


def stop_process(proc: subprocess.Popen, *, timeout_s: float, sig: int = signal.SIGINT) -> int:
    """`sig` (SIGINT: a clean stop for our CLIs) to the child's process group, then SIGKILL to the
    group after `timeout_s`; returns the child's status."""
    if proc.poll() is None:
        _signal_group(proc, sig)
        _signal_group(proc, signal.SIGCONT)  # a stopped (SIGSTOP, debugger) child handles it now, not at the timeout
        try:
            return proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            log.warning(
                "pid %d did not stop within %.1f s of %s: killing it", proc.pid, timeout_s, signal.Signals(sig).name
            )
            _signal_group(proc, signal.SIGKILL)
    status = proc.wait()
    _signal_group(proc, signal.SIGKILL)  # whatever it left behind in its group
    return status


def _signal_group(proc: subprocess.Popen, sig: int) -> None:
    """`sig` to the group a `spawn`ed child leads (it exists while any member lives, even after the
    leader was reaped), or to the process alone for anything else."""
    try:
        if isinstance(proc, Child):
            os.killpg(proc.pid, sig)
        elif proc.poll() is None:
            proc.send_signal(sig)
    except (ProcessLookupError, PermissionError):
        pass
