"""The supervisor process (see `g1runtime.backends.supervisor` for the design): it waits on the
heartbeat pipe and, when the control loop is gone, damps rt/lowcmd for its window, then exits.

    python -m g1runtime.backends.supervisor_process ...   # started by Supervisor.start, never by hand
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import select
import signal
import sys
import time

import numpy as np

from firmware_msgs.codec import LowCmdEncoder
from firmware_msgs.g1_joints import NUM_JOINTS
from g1runtime.backends.supervisor import STAND_DOWN
from g1runtime.system.process import LIFELINE_ENV, PARENT_ENV
from g1runtime.transport import Role, Topic, open_transport

log = logging.getLogger("g1run-supervisor")

TOOK_OVER = 3
"""Exit status after a takeover (0 after a stand-down)."""


def _watch(fd: int, lapse_s: float | None, slice_s: float = 0.01) -> tuple[str | None, int]:
    """Block on the heartbeat. Returns (None, _) for a stand-down (or EOF before arming), else
    (why it takes over, the mode_machine of the last beat)."""
    armed, quiet, last = False, 0.0, time.monotonic()
    mode_machine, pending = 0, b""
    while True:
        readable, _, _ = select.select([fd], [], [], slice_s)
        now = time.monotonic()
        step, last = min(now - last, 2 * slice_s), now
        if readable:
            data = os.read(fd, 4096)
            if not data:
                return ("g1run is gone (its heartbeat pipe closed)" if armed else None), mode_machine
            data, pending = pending + data, b""
            if len(data) % 2:  # a message split by the read: keep its first byte for the next one
                data, pending = data[:-1], data[-1:]
            for k in range(0, len(data), 2):
                if data[k : k + 1] == STAND_DOWN:
                    return None, mode_machine
                mode_machine = data[k + 1]
            armed, quiet = armed or len(data) > 0, 0.0
        elif armed and lapse_s is not None:
            quiet += step
            if quiet >= lapse_s:
                return f"no heartbeat from the control loop for {quiet * 1e3:.0f} ms (hung)", mode_machine


def _take_over(
    wire, encoder: LowCmdEncoder, reason: str, *, mode_machine: int, damping_s: float, rate_hz: float, kd: float
) -> int:
    log.critical(
        "TAKING OVER: %s; damping rt/lowcmd (kp 0, kd %g, mode_machine %d) at %g Hz for %g s",
        reason,
        kd,
        mode_machine,
        rate_hz,
        damping_s,
    )
    zeros, kds = np.zeros(NUM_JOINTS), np.full(NUM_JOINTS, kd)
    frame = encoder.encode(q=zeros, dq=zeros, tau=zeros, kp=zeros, kd=kds, mode=1, mode_machine=mode_machine)
    period, sent = 1.0 / rate_hz, 0
    start = time.monotonic()
    while (now := time.monotonic()) - start < damping_s:
        wire.publish(Topic.LOWCMD, frame)
        sent += 1
        time.sleep(max(0.0, start + sent * period - time.monotonic()))
    log.warning("damping sent: %d frames over %.2f s; exiting", sent, now - start)
    return TOOK_OVER


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="g1run-supervisor", description=__doc__.split("\n\n")[0])
    ap.add_argument("--transport", choices=("dds", "zenoh"), required=True)
    ap.add_argument("--wire", required=True, help="the transport's options as JSON")
    ap.add_argument("--tag", required=True)
    ap.add_argument("--damping-s", type=float, default=2.0)
    ap.add_argument("--lapse-s", type=float, default=None)
    ap.add_argument("--rate-hz", type=float, default=500.0)
    ap.add_argument("--kd", type=float, default=8.0)
    args = ap.parse_args(argv)
    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(levelname).1s %(name)s: %(message)s", datefmt="%H:%M:%S"
    )
    fd_text, parent = os.environ.pop(LIFELINE_ENV, None), os.environ.pop(PARENT_ENV, None)
    if fd_text is None or parent is None:
        log.error("no heartbeat pipe: the supervisor is started by g1run (backends.supervisor.Supervisor.start)")
        return 2
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a Ctrl-C meant for g1run must not stop its safety net
    encoder = LowCmdEncoder()  # built (and used once) now, so that taking over does nothing for the first time
    zeros = np.zeros(NUM_JOINTS)
    encoder.encode(q=zeros, dq=zeros, tau=zeros, kp=zeros, kd=np.full(NUM_JOINTS, args.kd), mode=1, mode_machine=0)
    with open_transport(args.transport, Role.SUPERVISOR, tag=args.tag, **json.loads(args.wire)) as wire:
        print("ready", flush=True)
        reason, mode_machine = _watch(int(fd_text), args.lapse_s)
        if reason is None:
            return 0
        if "hung" in reason and os.getppid() == int(parent):
            # A loop that stopped ticking is not trusted to resume: between its next re-send and its
            # next control tick it would command stiffly once more. It is ended, then damped.
            log.critical("killing g1run (pid %s): its control loop is hung", parent)
            os.kill(int(parent), signal.SIGKILL)
        return _take_over(
            wire, encoder, reason, mode_machine=mode_machine, damping_s=args.damping_s, rate_hz=args.rate_hz, kd=args.kd
        )


if __name__ == "__main__":
    sys.exit(main())
