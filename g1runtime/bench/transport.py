"""Transport benchmark: two processes ping-pong at the control rate; prints, never asserts.

    g1bench transport [--cases dds,dds-listener,dds-typed,zenoh] [--rate-hz 500] [--duration-s 10]

The controller process sends a ping on rt/lowcmd (a LowCmd_, 1004 B) every period on an
absolute-deadline schedule; the robot process (this module with --peer) waits for it like a robot
loop would (`wait_newer`) and answers on rt/lowstate with a LowState_ (2092 B) carrying the same
counter. A tick whose wake-up is more than half a period late is skipped (and counted), so
that late wake-ups do not send two pings back to back, which keep-last-1 would count as loss.
(A 2092-byte ping on rt/lowcmd is refused by the role/size checks; the pair
LowCmd_ → LowState_ is the control loop's own round trip.) The counter rides in framed bytes
4..12, which both types leave to plain fields; CRCs are not checked here.

Reported per case: RTT p50/p99/max over all pongs, the same p99 without samples above 10 ms, the
count of those (this VM stalls for ~100–150 ms every ~9 s), loss (pings without a pong), the
publish-call cost on both sides, and CPU use of both processes.

Cases: dds (raw bytes, WaitSet reader thread), dds-listener (raw bytes, DDS-listener receive),
dds-typed (both sides write through the binding's typed IdlStruct `DataWriter.write`, as
Unitree's SDK does; receive is raw), zenoh (raw bytes over tcp/127.0.0.1), and
dds-stalled-reader: the publish-call cost of our reliable KEEP_LAST 1 writer with no reader, with
a *reliable* reader in another process, and with that process frozen (SIGSTOP) so it never
acknowledges — the case where a reliable writer could block (it does not with KEEP_LAST 1).
"""

from __future__ import annotations

import argparse
import logging
import os
import resource
import signal
import socket
import struct
import subprocess
import sys
import threading
import time

import numpy as np

from firmware_msgs import unitree_hg as hg
from firmware_msgs.codec import LOWSTATE, LowCmdEncoder
from g1runtime.commandline.options import CliParser
from g1runtime.system.process import spawn
from g1runtime.transport.base import Role, Topic, TransportError
from g1runtime.transport.dds_domains import private_domain

CASES = ("dds", "dds-listener", "dds-typed", "zenoh", "dds-stalled-reader")
STALL_NS = 10_000_000
_COUNTER = struct.Struct("<Q")  # framed bytes 4..12


def _ping_template() -> bytes:
    """A LowCmd_ (1004 B): mode 1, q = 0.01·i, kp 60, kd 1 on the 29 motors, mode_machine 5, CRC filled."""
    n = 29
    return LowCmdEncoder().encode(
        q=0.01 * np.arange(n),
        dq=np.zeros(n),
        tau=np.zeros(n),
        kp=np.full(n, 60.0),
        kd=np.ones(n),
        mode=1,
        mode_machine=5,
    )


def _pong_template() -> bytes:
    """A LowState_ (2092 B): mode_machine 5, tick 1, identity IMU, motor q = 0.01·i, CRC filled."""
    state = LOWSTATE.new()
    state["mode_machine"] = 5
    state["tick"] = 1
    state["imu_state"]["quaternion"] = (1.0, 0.0, 0.0, 0.0)
    state["motor_state"]["q"] = 0.01 * np.arange(state["motor_state"]["q"].size)
    return LOWSTATE.encode(state)


def _peer_command(case: str, args) -> list[str]:
    """The robot side: this module again, in a child process on the same interpreter."""
    return [
        sys.executable,
        "-m",
        "g1runtime.bench.transport",
        "--peer",
        "--case",
        case,
        "--domain",
        str(args.domain),
        "--port",
        str(args.port),
    ]


def _cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def _stats_us(values_ns) -> str:
    arr = np.asarray(values_ns, dtype=np.float64) / 1e3
    if arr.size == 0:
        return "n=0"
    return f"p50 {np.percentile(arr, 50):7.1f}  p99 {np.percentile(arr, 99):8.1f}  max {arr.max():9.1f} µs"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _open(case: str, role: Role, args):
    if case.startswith("dds"):
        from g1runtime.transport.dds import open_dds

        receive = "listener" if case == "dds-listener" else "waitset"
        return open_dds(role, iface="lo", domain=args.domain, receive=receive)
    from g1runtime.transport.zenoh import open_zenoh

    endpoint = f"tcp/127.0.0.1:{args.port}"
    if role is Role.ROBOT:
        return open_zenoh(role, listen=[endpoint], connect=[])
    return open_zenoh(role, connect=[endpoint], listen=[])


class _TypedWriter:
    """The SDK's path: a plain cyclonedds DataWriter of the IdlStruct, `write(sample)`."""

    def __init__(self, transport, topic: Topic, cls, template: bytes):
        from cyclonedds.pub import DataWriter
        from cyclonedds.topic import Topic as DdsTopic

        from g1runtime.transport.dds import writer_qos

        dp = transport.participant
        self.writer = DataWriter(dp, DdsTopic(dp, topic.value, cls), writer_qos())
        self.sample = cls.deserialize(template)

    def write_counter(self, counter: int) -> None:
        # bytes 4..12 are `version[0..1]` in LowState_; in LowCmd_ they hold mode_pr,
        # mode_machine, motor_cmd[0].mode (+pad) and motor_cmd[0].q
        s = self.sample
        if isinstance(s, hg.LowState_):
            s.version = [counter & 0xFFFFFFFF, counter >> 32]
        else:
            lo = counter & 0xFFFFFFFF
            s.mode_pr, s.mode_machine = lo & 0xFF, (lo >> 8) & 0xFF
            s.motor_cmd[0].mode = (lo >> 16) & 0xFF
            s.motor_cmd[0].q = struct.unpack("<f", struct.pack("<I", counter >> 32))[0]
        self.writer.write(s)


def _counter_of(data: bytes) -> int:
    b = bytearray(data[4:12])
    b[3] = 0  # LowCmd_ alignment padding after motor_cmd[0].mode: always sent as 0
    return _COUNTER.unpack(bytes(b))[0]


def _with_counter(template: bytearray, counter: int) -> bytes:
    _COUNTER.pack_into(template, 4, counter & ~(0xFF << 24))
    return bytes(template)


# ------------------------------------------------------------------------------------------------
# robot side (--peer)


def run_stalled_reader_peer(args) -> None:
    """A reliable reader of rt/lowcmd that takes nothing (the controller freezes this process)."""
    from cyclonedds.qos import Policy, Qos
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic as DdsTopic
    from cyclonedds.util import duration

    with _open("dds", Role.ROBOT, args) as wire:
        dp = wire.participant
        qos = Qos(
            Policy.Reliability.Reliable(duration(milliseconds=100)),
            Policy.History.KeepLast(1),
            Policy.Durability.Volatile,
        )
        reader = DataReader(dp, DdsTopic(dp, Topic.LOWCMD.value, hg.LowCmd_), qos)
        print("ready", flush=True)
        for _ in sys.stdin:
            pass
        del reader


def run_peer(args) -> None:
    if args.case == "dds-stalled-reader":
        run_stalled_reader_peer(args)
        return
    pong_tmpl = bytearray(_pong_template())
    with _open(args.case, Role.ROBOT, args) as wire:
        typed = _TypedWriter(wire, Topic.LOWSTATE, hg.LowState_, bytes(pong_tmpl)) if args.case == "dds-typed" else None
        pub_ns: list[int] = []
        wake_ns: list[int] = []
        skipped = [0]
        measuring = threading.Event()
        stop = threading.Event()

        def pong(sample) -> None:
            counter = _counter_of(sample.data)
            t0 = time.perf_counter_ns()
            try:
                if typed is not None:
                    typed.write_counter(counter)
                else:
                    wire.publish(Topic.LOWSTATE, _with_counter(pong_tmpl, counter))
            except TransportError:
                return
            if measuring.is_set():
                pub_ns.append(time.perf_counter_ns() - t0)

        def loop() -> None:
            seq = 0
            while not stop.is_set():
                try:
                    s = wire.wait_newer(Topic.LOWCMD, seq, 0.2)
                except TransportError:
                    return
                if s is not None:
                    if measuring.is_set():
                        wake_ns.append(time.monotonic_ns() - s.t_recv_ns)
                        skipped[0] += s.seq - seq - 1
                    seq = s.seq
                    pong(s)

        worker = threading.Thread(target=loop, daemon=True)
        worker.start()
        print("ready", flush=True)
        cpu0 = wall0 = 0.0
        for line in sys.stdin:
            cmd = line.strip()
            if cmd == "start":
                pub_ns.clear()
                wake_ns.clear()
                skipped[0] = 0
                cpu0, wall0 = _cpu_s(), time.monotonic()
                measuring.set()
            elif cmd == "stop":
                measuring.clear()
                cpu = (_cpu_s() - cpu0) / max(1e-9, time.monotonic() - wall0)
                print(
                    f"stats cpu={cpu * 100:.1f}% publish({len(pub_ns)}) {_stats_us(pub_ns)}"
                    f"|loop wake-up after receive {_stats_us(wake_ns)}; pings overwritten "
                    f"before the loop took them (keep-last-1): {skipped[0]}",
                    flush=True,
                )
        stop.set()
        worker.join(timeout=2)


# ------------------------------------------------------------------------------------------------
# controller side


def run_stalled_reader(args) -> None:
    ping = _ping_template()
    n = int(args.rate_hz * min(args.duration_s, 4.0))
    print(f"\n== dds-stalled-reader: publish-call cost, {n} writes at {args.rate_hz:g} Hz per phase")
    with _open("dds", Role.CONTROLLER, args) as wire:

        def phase(label: str) -> None:
            cost = []
            t0 = time.monotonic()
            for i in range(n):
                time.sleep(max(0.0, t0 + i / args.rate_hz - time.monotonic()))
                t = time.perf_counter_ns()
                wire.publish(Topic.LOWCMD, ping)
                cost.append(time.perf_counter_ns() - t)
            slow = sum(c > 10_000_000 for c in cost)
            print(f"  {label:34s} {_stats_us(cost)}  (> 10 ms: {slow})", flush=True)

        phase("no reader")
        peer = spawn(
            _peer_command("dds-stalled-reader", args), stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
        )
        assert peer.stdout is not None and peer.stdin is not None  # both piped
        try:
            if peer.stdout.readline().strip() != "ready":
                print("  reliable-reader peer did not start", flush=True)
                return
            time.sleep(1.0)  # discovery
            phase("reliable reader, alive")
            os.kill(peer.pid, signal.SIGSTOP)
            phase("reliable reader, frozen (SIGSTOP)")
            os.kill(peer.pid, signal.SIGCONT)
            phase("reliable reader, resumed")
        finally:
            os.kill(peer.pid, signal.SIGCONT)
            peer.stdin.close()
            try:
                peer.wait(timeout=10)
            except subprocess.TimeoutExpired:
                peer.kill()


def run_case(case: str, args) -> None:
    args.case = case
    args.domain = private_domain()
    args.port = _free_port()
    if case == "dds-stalled-reader":
        run_stalled_reader(args)
        return
    peer = spawn(_peer_command(case, args), stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert peer.stdout is not None and peer.stdin is not None  # both piped
    try:
        if peer.stdout.readline().strip() != "ready":
            print(f"{case}: peer did not start", flush=True)
            return
        _ping_pong(case, args, peer)
    finally:
        peer.stdin.close()
        try:
            peer.wait(timeout=10)
        except subprocess.TimeoutExpired:
            peer.kill()


def _ping_pong(case: str, args, peer) -> None:
    n = int(args.rate_hz * args.duration_s)
    period_ns = int(1e9 / args.rate_hz)
    t_send = np.zeros(n, dtype=np.int64)
    t_recv = np.zeros(n, dtype=np.int64)
    pub_ns = np.zeros(n, dtype=np.int64)
    ping_tmpl = bytearray(_ping_template())
    warm = {"got": False}
    base = 1 << 40  # warm-up counters stay below, measured ones above

    with _open(case, Role.CONTROLLER, args) as wire:
        typed = _TypedWriter(wire, Topic.LOWCMD, hg.LowCmd_, bytes(ping_tmpl)) if case == "dds-typed" else None

        def on_pong(sample) -> None:
            k = _counter_of(sample.data)
            if k >= base and k - base < n and t_recv[k - base] == 0:
                t_recv[k - base] = sample.t_recv_ns
            elif k < base:
                warm["got"] = True

        wire.add_listener(Topic.LOWSTATE, on_pong)

        def send(counter: int) -> int:
            t0 = time.perf_counter_ns()
            if typed is not None:
                typed.write_counter(counter)
            else:
                wire.publish(Topic.LOWCMD, _with_counter(ping_tmpl, counter))
            return time.perf_counter_ns() - t0

        t_start = time.monotonic()
        k = 0
        while not warm["got"]:  # discovery and connection, then one second of warm-up
            if time.monotonic() - t_start > 15:
                print(f"{case}: no pong within 15 s (discovery failed?)", flush=True)
                return
            send(k)
            k += 1
            time.sleep(0.01)
        t_warm = time.monotonic()
        while time.monotonic() - t_warm < 1.0:
            send(k)
            k += 1
            time.sleep(1.0 / args.rate_hz)
        time.sleep(0.05)

        peer.stdin.write("start\n")
        peer.stdin.flush()
        cpu0 = _cpu_s()
        t0 = time.monotonic_ns() + period_ns
        sent = np.zeros(n, dtype=bool)
        for i in range(n):
            deadline = t0 + i * period_ns
            while True:
                remaining = deadline - time.monotonic_ns()
                if remaining <= 0:
                    break
                time.sleep(remaining / 1e9)
            now = time.monotonic_ns()
            if now - deadline > period_ns // 2:
                continue  # woke too late: skip the tick rather than send two pings back to back
            t_send[i] = now
            sent[i] = True
            pub_ns[i] = send(base + i)
        wall = (time.monotonic_ns() - t0) / 1e9
        time.sleep(0.3)  # stragglers
        cpu = (_cpu_s() - cpu0) / wall
        peer.stdin.write("stop\n")
        peer.stdin.flush()
        peer_stats = peer.stdout.readline().strip()

    got = (t_recv > 0) & sent
    rtt = (t_recv - t_send)[got]
    stalls = int((rtt > STALL_NS).sum())
    calm = rtt[rtt <= STALL_NS]
    n_sent = int(sent.sum())
    loss = n_sent - int(got.sum())
    print(f"\n== {case}: {n} pings at {args.rate_hz:g} Hz over {args.duration_s:g} s")
    print(f"  RTT all          {_stats_us(rtt)}")
    print(f"  RTT <=10 ms      {_stats_us(calm)}   (samples >10 ms: {stalls})")
    print(
        f"  loss             {loss} of {n_sent} sent ({100.0 * loss / max(1, n_sent):.2f} %); "
        f"{n - n_sent} ticks skipped because the sender woke > half a period late"
    )
    print(
        f"  controller publish ({'typed LowCmd_' if typed else 'raw LowCmd_ bytes'}) "
        f"{_stats_us(pub_ns[sent])}   cpu={cpu * 100:.1f}%"
    )
    pong_stats, _, wake_stats = peer_stats.removeprefix("stats ").partition("|")
    print(f"  robot pong ({'typed LowState_' if case == 'dds-typed' else 'raw LowState_ bytes'}) {pong_stats}")
    print(f"  robot {wake_stats}", flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = CliParser(prog="g1bench transport", description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(CASES), help=f"comma list of {', '.join(CASES)}")
    ap.add_argument("--rate-hz", type=float, default=500.0)
    ap.add_argument("--duration-s", type=float, default=10.0)
    ap.add_argument("--peer", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--case", default="dds", help=argparse.SUPPRESS)
    ap.add_argument("--domain", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--port", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="  [%(name)s] %(message)s")
    if args.peer:
        run_peer(args)
        return 0
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    for case in cases:
        if case not in CASES:
            ap.error(f"unknown case {case!r}; expected some of {', '.join(CASES)}")
    print(
        f"transport benchmark: python {sys.version.split()[0]}, {os.cpu_count()} CPUs, "
        f"loopback; the VM stalls ~100-150 ms every ~9 s (counted as >10 ms)",
        flush=True,
    )
    for case in cases:
        run_case(case, args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
