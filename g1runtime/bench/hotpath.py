"""Where does a real-time control tick lose its time? One tick, many surroundings, one run.

Run: `g1bench hotpath [--ticks 300] [--json PATH]`.

The same recorded LowState_/IMU sequence (from a lockstep run of the mirror) is replayed
through the real `ControlLoop` tick over an in-process bus, so the work per tick is identical in
every condition; only what surrounds the tick changes:

- hot: ticks back to back (the floor: caches and branch predictors warm);
- cache_cold: back to back, but 8 MB of memory is swept between ticks (what the mirror's physics,
  or any other process on the core, does to the caches in lockstep);
- physics: back to back, with one control period of MuJoCo physics (the seated scene, 10 substeps)
  between ticks on the same core: what the in-process mirror does in lockstep, without its wire;
- sleep_20ms: one tick per 20 ms period, sleeping in between (the core idles, caches go cold,
  the kernel's wake-up latency adds nothing to compute but the caches' state does);
- resend_2ms: as the real loop: wake every 2 ms to re-send the last command, tick every 20 ms;
- spin_0.5ms: like sleep_20ms, but the last 0.5 ms before the tick is spun (`rt.sleep_until`);
- rehearse: like spin_0.5ms, with the loop's rehearsal (`ControlLoop.rehearse`) 0.5 ms before;
- dds_receiver: like sleep_20ms, with a CycloneDDS reader thread in this process receiving
  LowState_ at 500 Hz from a publisher process on loopback (the receive thread of g1run);
- gc_frozen: like dds_receiver, after `gc.freeze()` (collections skip the set-up's objects).

Each condition reports the loop's own tick compute (state decode → … → encoded command) p50/p99/max
for each hot path the loop offers; a `StallMonitor` reports the machine's stalls apart.
"""

from __future__ import annotations

import argparse
import gc
import subprocess
import sys
import time
from collections.abc import Callable

import numpy as np

from g1runtime.bench.timing import print_and_save
from g1runtime.system.rt import StallMonitor, sleep_until
from g1runtime.transport.dds_domains import private_domain

PERIOD_S = 0.02
CONDITIONS = (
    "hot",
    "cache_cold",
    "physics",
    "sleep_20ms",
    "resend_2ms",
    "spin_0.5ms",
    "rehearse",
    "dds_receiver",
    "gc_frozen",
)


def record(ticks: int) -> list[tuple[bytes, bytes]]:
    """(LowState_, IMUState_) bytes answering each of `ticks` lockstep control ticks (autostart)."""
    from g1runtime.mirror.node import Mirror, MirrorConfig
    from g1runtime.policy import DEFAULT_POLICY, load_policy
    from g1runtime.runtime.commands import FixedCommand
    from g1runtime.runtime.loop import ControlLoop
    from g1runtime.sim.physics import SeatedG1Sim
    from g1runtime.transport import InprocBus, Role, Topic

    bus = InprocBus()
    monitor = bus.endpoint(Role.MONITOR)
    frames: list[tuple[bytes, bytes]] = []
    imu: list[bytes] = [b""]
    monitor.add_listener(Topic.SECONDARY_IMU, lambda s: imu.__setitem__(0, s.data))
    monitor.add_listener(Topic.LOWSTATE, lambda s: frames.append((s.data, imu[0])))
    mirror = Mirror(SeatedG1Sim.from_config(), bus.endpoint(Role.ROBOT), MirrorConfig(lockstep=True))
    loop = ControlLoop(
        transport=bus.endpoint(Role.CONTROLLER),
        policy=load_policy(DEFAULT_POLICY),
        commands=FixedCommand((0.3, 0.0, 0.0)),
        config=_loop_config(ticks * PERIOD_S, lockstep=True),
    )
    mirror.start()
    loop.run()
    mirror.close()
    return [(state, imu_bytes or state) for state, imu_bytes in frames if imu_bytes]


def _loop_config(duration_s: float, **kw):
    from g1runtime.runtime.loop import LoopConfig
    from g1runtime.runtime.state_machine import StateMachineConfig

    return LoopConfig(
        autostart=True,
        duration_s=duration_s,
        **kw,
        state_machine=StateMachineConfig(ramp_s=0.5, blend_s=0.1, stop_hold_s=0.1, damping_exit_s=0.0),
    )


class Replay:
    """A fresh ControlLoop fed one recorded frame per tick over an in-process bus."""

    def __init__(self, frames: list[tuple[bytes, bytes]], hot_path: str = "lean", **loop_kw):
        from g1runtime.bench.reference_path import HOT_PATHS
        from g1runtime.policy import DEFAULT_POLICY, load_policy
        from g1runtime.runtime.commands import FixedCommand
        from g1runtime.runtime.loop import ControlLoop
        from g1runtime.transport import InprocBus, Role, Topic

        self._topic = Topic
        bus = InprocBus()
        self._robot = bus.endpoint(Role.ROBOT)
        self.frames = frames
        self.loop = ControlLoop(
            transport=bus.endpoint(Role.CONTROLLER),
            policy=load_policy(DEFAULT_POLICY),
            commands=FixedCommand((0.3, 0.0, 0.0)),
            config=_loop_config(len(frames) * PERIOD_S, lockstep=True, **loop_kw),
            hot_path=HOT_PATHS[hot_path],
        )
        self._k = 0
        self._feed()
        self.loop.start()

    def _feed(self) -> None:
        state, imu = self.frames[self._k % len(self.frames)]
        self._robot.publish(self._topic.SECONDARY_IMU, imu)
        self._robot.publish(self._topic.LOWSTATE, state)

    def tick(self) -> tuple[float, float, float]:
        """One control tick on the next frame: the loop's tick compute (wall, s), this thread's CPU
        time over the tick (s; what the code cost, preemption and GIL waits excluded) and the ONNX
        Runtime call inside it (wall, s; 0 outside the policy state)."""
        self._k += 1
        self._feed()
        inferences = len(self.loop.inference)
        cpu0 = time.thread_time()
        self.loop.step(self._k * PERIOD_S)
        cpu = time.thread_time() - cpu0
        return self.loop.compute.last, cpu, self.loop.inference.last if len(self.loop.inference) > inferences else 0.0

    def resend(self) -> None:
        self.loop.resend()

    def rehearse(self) -> None:
        self.loop.rehearse()


def _sweep(buffer: np.ndarray) -> None:
    buffer[::16] += 1  # one write per 64-byte line


def run_condition(name: str, frames, ticks: int, loop_kw: dict) -> np.ndarray:
    """(ticks, 3) µs: tick compute (wall), the thread's CPU time and the ONNX call per tick, under `name`."""
    replay = Replay(frames, **loop_kw)
    out = np.empty((ticks, 3))
    sweep = np.zeros(2 << 20, dtype=np.float32)  # 8 MB
    sim = substeps = None
    if name == "physics":
        from g1runtime.sim.physics import SeatedG1Sim

        sim = SeatedG1Sim.from_config()
        substeps = max(1, round(PERIOD_S / sim.timestep_s))
    deadline = time.monotonic()
    for k in range(ticks):
        deadline += PERIOD_S
        if name == "cache_cold":
            _sweep(sweep)
        elif sim is not None and substeps is not None:
            sim.step(substeps)
        elif name == "resend_2ms":
            for j in range(1, 10):
                sleep_until(deadline - PERIOD_S + j * 0.002, spin_s=0.0)
                replay.resend()
            sleep_until(deadline, spin_s=0.0)
        elif name == "spin_0.5ms":
            sleep_until(deadline, spin_s=0.0005)
        elif name == "rehearse":
            sleep_until(deadline - 0.0005, spin_s=0.0)
            replay.rehearse()
            sleep_until(deadline, spin_s=0.0005)
        elif name != "hot":
            sleep_until(deadline, spin_s=0.0)
        out[k] = replay.tick()
    return out * 1e6


def _publisher(domain: int, seconds: float) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "g1runtime.bench.hotpath", "--publish", str(domain), str(seconds)])


def publish_states(domain: int, seconds: float) -> None:
    """The publisher process: recorded-size LowState_ at 500 Hz on loopback DDS."""
    from firmware_msgs.codec import LOWSTATE
    from g1runtime.transport import Role, Topic
    from g1runtime.transport.dds import DdsConfig, DdsTransport

    data = LOWSTATE.encode(LOWSTATE.new())
    with DdsTransport(Role.ROBOT, DdsConfig(iface="lo", domain=domain)) as robot:
        t = time.monotonic()
        end = t + seconds
        while t < end:
            robot.publish(Topic.LOWSTATE, data)
            t += 0.002
            time.sleep(max(t - time.monotonic(), 0.0))


def run(
    ticks: int = 300,
    paths: tuple[str, ...] | None = None,
    conditions: tuple[str, ...] = CONDITIONS,
    progress: Callable[[str], None] = lambda s: None,
) -> dict:
    """Every condition × hot path; returns {condition: {path: {p50, p99, max}}, "stalls": …}."""
    from g1runtime.bench.reference_path import HOT_PATHS
    from g1runtime.transport import Role
    from g1runtime.transport.dds import DdsConfig, DdsTransport

    paths = paths or tuple(HOT_PATHS)
    frames = record(ticks + 10)
    results: dict = {"ticks": ticks, "conditions": {}}
    with StallMonitor() as stalls:
        for name in conditions:
            receiver = publisher = None
            if name in ("dds_receiver", "gc_frozen"):
                domain = private_domain()
                publisher = _publisher(domain, 2 * len(paths) * ticks * PERIOD_S + 10)
                receiver = DdsTransport(Role.CONTROLLER, DdsConfig(iface="lo", domain=domain))
                if name == "gc_frozen":
                    gc.collect()
                    gc.freeze()
            try:
                row = {}
                for path in paths:
                    us = run_condition(name, frames, ticks, {"hot_path": path})
                    onnx = us[:, 2][us[:, 2] > 0]
                    row[path] = {
                        "wall": _percentiles(us[:, 0]),
                        "cpu": _percentiles(us[:, 1]),
                        "onnx": _percentiles(onnx) if onnx.size else None,
                    }
                    progress(
                        f"{name:13s} {path:9s} wall {_fmt(row[path]['wall'])}   cpu {_fmt(row[path]['cpu'])}   "
                        f"onnx {_fmt(row[path]['onnx']) if onnx.size else '-'}"
                    )
                results["conditions"][name] = row
            finally:
                if receiver is not None:
                    receiver.close()
                if publisher is not None:
                    publisher.kill()
                    publisher.wait()
                gc.unfreeze()
    results["stalls"] = stalls.summary()
    return results


def _percentiles(us: np.ndarray) -> dict[str, float]:
    return {
        "p50": round(float(np.percentile(us, 50)), 1),
        "p99": round(float(np.percentile(us, 99)), 1),
        "max": round(float(us.max()), 1),
    }


def _fmt(d: dict | None) -> str:
    if d is None:
        return "     -      -      -"
    return f"{d['p50']:6.0f} {d['p99']:6.0f} {d['max']:6.0f}"


def report(results: dict) -> str:
    conditions = results["conditions"]
    paths = list(next(iter(conditions.values())))
    lines = [
        f"tick compute by surroundings, µs ({results['ticks']} ticks each; p50 p99 max; "
        "wall = the loop's tick compute, cpu = the thread's CPU time in it, onnx = ONNX Runtime's call in it)",
        "  condition    " + "".join(f"{p + ' wall':>22s}{p + ' cpu':>22s}{p + ' onnx':>22s}" for p in paths),
    ]
    for name, row in conditions.items():
        lines.append(
            f"  {name:12s} "
            + "".join(
                f"{_fmt(row[p]['wall']):>22s}{_fmt(row[p]['cpu']):>22s}"
                f"{_fmt(row[p]['onnx']) if row[p]['onnx'] else '-':>22s}"
                for p in paths
            )
        )
    s = results["stalls"]
    lines.append(
        f"  machine stalls > {s['threshold_ms']:.0f} ms: {s['stall_share_pct']}% of {s['wall_s']} s "
        f"({s['stalls']} stalls, largest {s['largest_stall_ms']} ms); 1 ms sleep overshoot "
        f"p50/p99 {s['wakeup_overshoot_us']['p50']}/{s['wakeup_overshoot_us']['p99']} µs"
    )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="g1bench hotpath", description=__doc__.splitlines()[0])
    p.add_argument("--ticks", type=int, default=300, help="ticks per condition and hot path")
    p.add_argument("--conditions", nargs="+", choices=CONDITIONS, default=list(CONDITIONS))
    p.add_argument("--json", help="also write the numbers here")
    p.add_argument("--publish", nargs=2, metavar=("DOMAIN", "SECONDS"), help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.publish:
        publish_states(int(args.publish[0]), float(args.publish[1]))
        return 0
    results = run(args.ticks, conditions=tuple(args.conditions), progress=lambda s: print(s, flush=True))
    return print_and_save(report(results), results, args.json)


if __name__ == "__main__":
    raise SystemExit(main())
