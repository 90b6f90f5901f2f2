"""The other process of the transport tests: a robot, a controller, an SDK-style typed peer or an
RPC server, on loopback only. Run by the tests through `PeerProcess`; also usable by hand:

    python -m tests.support.transport_peer --kind dds --domain 150 --role robot \\
        --publish rt/lowstate=tests/vectors/lowstate_pattern.cdr --expect rt/lowcmd --out /tmp/x

It prints "ready" once its endpoints exist, "got <topic> <n bytes>" for the first sample of every
expected topic (whose bytes it writes to <out>/<topic with / as _>.bin), and stops cleanly when its
stdin closes (or after --max-s).
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path

from tests.support import ROOT
from tests.support.loopback import SDK_STYLE_XML


class PeerProcess:
    """This module in a subprocess (`python -m`, from the repository root), stdout read line-wise in the background."""

    def __init__(self, *args: str, env: dict | None = None):
        full_env = dict(os.environ, PYTHONPATH=str(ROOT))
        full_env.update(env or {})
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tests.support.transport_peer", *args],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=full_env,
            cwd=ROOT,
        )
        self._lines: queue.Queue[str | None] = queue.Queue()
        self.stderr = ""
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self) -> None:
        for line in self.proc.stdout:
            self._lines.put(line.rstrip("\n"))
        self._lines.put(None)

    def wait_line(self, prefix: str, timeout_s: float = 20.0) -> str:
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError(f"peer printed no {prefix!r} within {timeout_s} s; stderr: {self._stderr_now()}")
            try:
                line = self._lines.get(timeout=remaining)
            except queue.Empty:
                continue
            if line is None:
                raise RuntimeError(
                    f"peer exited (rc {self.proc.wait()}) before {prefix!r}; stderr: {self._stderr_now()}"
                )
            if line.startswith(prefix):
                return line

    def _stderr_now(self) -> str:
        if self.proc.poll() is None:
            return "(still running)"
        return self.proc.stderr.read()[-2000:]

    def stop(self, timeout_s: float = 15.0) -> int:
        """Close its stdin (it exits cleanly); kill it if it does not. Returns the exit code."""
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        try:
            rc = self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            raise
        self.stderr = self.proc.stderr.read()
        return rc

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        if self.proc.poll() is None:
            self.stop()


# ------------------------------------------------------------------------------------------------
# the peer itself


def _topic_file(topic: str) -> str:
    return topic.replace("/", "_") + ".bin"


def _parse_pairs(pairs: list[str]) -> list[tuple[str, bytes]]:
    out = []
    for pair in pairs:
        topic, _, path = pair.partition("=")
        out.append((topic, Path(path).read_bytes()))
    return out


def _run_transport(args, stop: threading.Event) -> None:
    from g1runtime.transport import Role, Topic

    role = Role(args.role)
    if args.kind == "dds":
        from g1runtime.transport.dds import open_dds

        wire = open_dds(role, iface="lo", domain=args.domain)
    else:
        from g1runtime.transport.zenoh import open_zenoh

        wire = open_zenoh(role, listen=args.listen, connect=args.connect)
    server = None
    with wire:
        if args.rpc_mode is not None:
            server = _rpc_server(wire, args.rpc_mode)
        publish = [(Topic(t), data) for t, data in _parse_pairs(args.publish)]
        pending = {Topic(t) for t in args.expect}
        print("ready", flush=True)
        while not stop.is_set():
            for topic, data in publish:
                wire.publish(topic, data)
            for topic in list(pending):
                sample = wire.latest(topic)
                if sample is not None:
                    pending.discard(topic)
                    (Path(args.out) / _topic_file(topic.value)).write_bytes(sample.data)
                    print(f"got {topic.value} {len(sample.data)}", flush=True)
            stop.wait(args.period_s)
        if server is not None:
            server.close()


def _rpc_server(wire, mode_name: str):
    """A motion switcher as a robot would run it: CheckMode reports `mode_name` until released."""
    from g1runtime.transport.motion_switcher import API_VERSION, SERVICE, Api
    from g1runtime.transport.rpc import RpcServer

    state = {"name": mode_name}

    def check_mode(_parameter: str):
        return 0, json.dumps({"form": "0", "name": state["name"]})

    def release_mode(_parameter: str):
        state["name"] = ""
        return 0, "{}"

    return RpcServer(
        wire, SERVICE, {Api.CHECK_MODE: check_mode, Api.RELEASE_MODE: release_mode}, api_version=API_VERSION
    )


def _run_sdk_style(args, stop: threading.Event) -> None:
    """What Unitree's SDK does: the generic IdlStruct path on a plain participant."""
    from cyclonedds.domain import Domain, DomainParticipant
    from cyclonedds.pub import DataWriter
    from cyclonedds.qos import Policy, Qos
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic
    from cyclonedds.util import duration

    from firmware_msgs import unitree_hg as hg

    types = {"rt/lowcmd": hg.LowCmd_, "rt/lowstate": hg.LowState_}
    domain = Domain(args.domain, SDK_STYLE_XML)
    dp = DomainParticipant(args.domain)
    wqos = Qos(
        Policy.Reliability.Reliable(duration(milliseconds=100)), Policy.History.KeepLast(1), Policy.Durability.Volatile
    )
    rqos = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(1), Policy.Durability.Volatile)
    writers = []
    for name, data in _parse_pairs(args.publish):
        cls = types[name]
        writers.append((DataWriter(dp, Topic(dp, name, cls), wqos), cls.deserialize(data)))
    readers = {name: DataReader(dp, Topic(dp, name, types[name]), rqos) for name in args.expect}
    print("ready", flush=True)
    while not stop.is_set():
        for writer, sample in writers:
            writer.write(sample)
        for name, reader in list(readers.items()):
            for sample in reader.take(1):
                if isinstance(sample, types[name]):
                    data = sample.serialize()
                    (Path(args.out) / _topic_file(name)).write_bytes(data)
                    print(f"got {name} {len(data)}", flush=True)
                    del readers[name]
        stop.wait(args.period_s)
    del writers, readers, dp, domain


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--kind", choices=("dds", "zenoh", "sdk"), required=True)
    ap.add_argument("--role", default="robot")
    ap.add_argument("--domain", type=int, default=150)
    ap.add_argument("--listen", action="append", default=[])
    ap.add_argument("--connect", action="append", default=[])
    ap.add_argument("--publish", action="append", default=[], metavar="TOPIC=FILE")
    ap.add_argument("--expect", action="append", default=[], metavar="TOPIC")
    ap.add_argument("--out", default=".")
    ap.add_argument("--period-s", type=float, default=0.01)
    ap.add_argument("--rpc-mode", default=None, help="also serve motion_switcher with this mode")
    ap.add_argument("--max-s", type=float, default=60.0)
    args = ap.parse_args()

    stop = threading.Event()

    def watch_stdin() -> None:
        sys.stdin.read()  # returns at EOF: the test closed our stdin
        stop.set()

    threading.Thread(target=watch_stdin, daemon=True).start()
    timer = threading.Timer(args.max_s, stop.set)
    timer.daemon = True
    timer.start()
    if args.kind == "sdk":
        _run_sdk_style(args, stop)
    else:
        _run_transport(args, stop)


if __name__ == "__main__":
    main()
