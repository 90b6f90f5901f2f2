"""Samples a telemetry pipeline sees: tick records, battery and truth messages, and who listens where."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from firmware_msgs.bms import bms_fields_from
from firmware_msgs.codec import BMSSTATE, TRUTH
from g1runtime.runtime.loop import TickRecord
from g1runtime.sim.battery import Battery
from g1runtime.sim.model import SEATED
from g1runtime.transport.base import Sample


def record(t: float, state: str = "HOLD", faults: int = 0) -> TickRecord:
    """A plausible control tick for telemetry sinks (seated pose + a per-joint offset)."""
    q = SEATED.joint_array() + 0.01 * np.arange(29)
    return TickRecord(
        t=t,
        state=state,
        q=q,
        dq=np.full(29, 0.1),
        tau_est=np.full(29, 2.0),
        q_target=q + 0.001,
        command=np.array([0.3, 0.0, 0.1]),
        gravity=np.array([0.0, 0.0, -1.0]),
        tilt_rad=0.02,
        period_err_us=4.0,
        compute_us=250.0,
        inference_us=60.0,
        faults=faults,
    )


def bms_sample(seq: int) -> Sample:
    """A BmsState_ sample of a fresh battery model."""
    rec = BMSSTATE.new()
    for name, value in bms_fields_from(Battery().reading()).items():
        rec[name] = value
    return Sample(data=BMSSTATE.encode(rec), t_recv_ns=0, seq=seq)


def truth_bytes(t: float) -> bytes:
    """A mirror sim/truth sample at time t: seated pose, upright, a small heading twist."""
    rec = TRUTH.new()
    rec["time_s"] = t
    rec["pelvis_pos_m"] = [-0.06, 0.0, 0.45]
    rec["pelvis_quat_wxyz"] = [1.0, 0.0, 0.0, 0.0]
    rec["chair_quat_wxyz"] = [1.0, 0.0, 0.0, 0.0]
    rec["pelvis_twist_heading"] = [0.25, 0.0, 0.05]
    return TRUTH.encode(rec)


def listening_addresses_of(pid: int) -> list[tuple[str, int]]:
    """(address, port) of every TCP socket `pid` listens on (from /proc; IPv4 and IPv6)."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    out = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        if not os.path.exists(table):
            continue
        for line in Path(table).read_text().splitlines()[1:]:
            fields = line.split()
            local, state, inode = fields[1], fields[3], fields[9]
            if state != "0A" or inode not in inodes:  # 0A = LISTEN
                continue
            hex_addr, hex_port = local.split(":")
            if len(hex_addr) == 8:
                addr = ".".join(str(int(hex_addr[i : i + 2], 16)) for i in (6, 4, 2, 0))
            else:
                addr = "::" if int(hex_addr, 16) == 0 else hex_addr
            out.append((addr, int(hex_port, 16)))
    return out
