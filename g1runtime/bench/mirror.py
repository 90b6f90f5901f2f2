"""Headless real-time factor of the MuJoCo mirror, unpaced, with a state on the wire every step.

    g1bench mirror [--steps 200] [--repeats 20]

Prints, never asserts. All cases on one core from the same settled seated state (the robot
holding the seated default with mjlab's gains), each repeat restoring that state; best and
median repeat reported (the VM stalls ~150 ms every ~9 s, which lands in single repeats).
Real-time factor = simulated time / wall time. Cases, cumulative, per 5 ms physics step:

* raw          — mujoco.mj_step alone (ctrl frozen at the hold torques);
* pd           — SeatedG1Sim.step(1): the motor law in Python before every step;
* pd+robot_state — plus robot_state() (what `g1bench sim` reports, for reference);
* pd+encode    — plus the mirror's LowState_ fill + CRC + CDR gather (StateWriter), no publish;
* pd+publish   — plus publishing it on an InprocBus with a controller endpoint subscribed;
* pd+publish+imu — plus the torso IMU (rt/secondary_imu) encoded and published;
* mirror       — Mirror.advance(1) + Mirror.publish_state(): the above plus the per-step positive
                 work integral, the battery and motor-temperature model (every 50 ms), BmsState_
                 (10 Hz) and Truth_ (50 Hz).

Then a per-call breakdown of the wire part (µs): fill, CRC, gather, publish, IMU.
"""

from __future__ import annotations

import timeit
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from firmware_msgs.codec import LOWSTATE, LowCmdEncoder
from firmware_msgs.crc import crc_of_image
from firmware_msgs.g1_joints import KD_MJLAB, KP_MJLAB
from g1runtime.bench.sim import physics_cases, settle
from g1runtime.bench.timing import time_repeats
from g1runtime.commandline.options import CliParser
from g1runtime.mirror.node import Mirror, MirrorConfig
from g1runtime.mirror.wire import StateWriter
from g1runtime.sim.model import SEATED
from g1runtime.sim.physics import SeatedG1Sim
from g1runtime.transport import InprocBus, Role, Topic


@dataclass(frozen=True, kw_only=True)
class BenchConfig:
    """What to measure."""

    steps: int = 200
    """Physics steps per timed repeat."""
    repeats: int = 20
    """Timed repeats per case."""
    settle_s: float = 2.0
    """Simulated seconds of seated hold before timing."""


def _us(fn: Callable[[], object], n: int = 5000) -> float:
    return min(timeit.repeat(fn, number=n, repeat=5)) / n * 1e6


def run(cfg: BenchConfig) -> None:
    bus = InprocBus()
    ctrl = bus.endpoint(Role.CONTROLLER)
    robot = bus.endpoint(Role.ROBOT)
    sim = SeatedG1Sim.from_config()
    mirror = Mirror(sim, robot, MirrorConfig(lockstep=True, gamepad_device=None))
    mirror.start()  # seated, motors disabled: give it the hold command through the wire
    zeros = np.zeros(29)
    ctrl.publish(
        Topic.LOWCMD,
        LowCmdEncoder().encode(q=SEATED.joint_array(), dq=zeros, tau=zeros, kp=KP_MJLAB, kd=KD_MJLAB, mode_machine=5),
    )
    restore = settle(sim, cfg.settle_s)
    data = sim.data
    writer = StateWriter(sim, mode_machine=5)
    remote = bytes(40)
    n = cfg.steps
    raw, pd, pd_state = physics_cases(sim, n)

    def pd_encode() -> None:
        for k in range(n):
            sim.step(1)
            writer.lowstate_bytes(k, remote)

    def pd_publish() -> None:
        for k in range(n):
            sim.step(1)
            robot.publish(Topic.LOWSTATE, writer.lowstate_bytes(k, remote))

    def pd_publish_imu() -> None:
        for k in range(n):
            sim.step(1)
            robot.publish(Topic.SECONDARY_IMU, writer.torso_imu_bytes())
            robot.publish(Topic.LOWSTATE, writer.lowstate_bytes(k, remote))

    def full() -> None:
        for _ in range(n):
            mirror.advance(1)
            mirror.publish_state()

    cases = [
        ("raw", raw),
        ("pd", pd),
        ("pd+robot_state", pd_state),
        ("pd+encode", pd_encode),
        ("pd+publish", pd_publish),
        ("pd+publish+imu", pd_publish_imu),
        ("mirror", full),
    ]
    sim_s = n * sim.timestep_s
    print(f"{n} steps × {cfg.repeats} repeats, dt {sim.timestep_s * 1e3:g} ms, contacts {data.ncon}, one core")
    print(f"{'case':<16} {'best RTF':>9} {'median RTF':>11} {'µs/step (best)':>15}")
    best_us = {}
    for name, body in cases:
        walls = time_repeats(restore, body, cfg.repeats)
        best, median = walls.min(), float(np.median(walls))
        best_us[name] = best / n * 1e6
        print(f"{name:<16} {sim_s / best:>8.1f}× {sim_s / median:>10.1f}× {best_us[name]:>14.1f}")

    restore()
    sim.step(1)
    rec = writer.lowstate
    print("\nwire part per published state (µs, best of 5):")
    fill = _us(
        lambda: (
            writer._fill_imu(writer._pelvis_dst, writer._pelvis),
            [dst.__setitem__(slice(None), src) for src, dst in writer._dst_motor],
        )
    )
    crc = _us(lambda: crc_of_image(rec.image))
    encode = _us(lambda: LOWSTATE.encode(rec))
    data_bytes = LOWSTATE.encode(rec)
    publish = _us(lambda: robot.publish(Topic.LOWSTATE, data_bytes))
    imu = _us(lambda: writer.torso_imu_bytes())
    remote_sample = _us(lambda: mirror.remote.sample(1.0))
    print(f"  fill (q, dq, tau, IMU + rpy)   {fill:6.1f}")
    print(f"  CRC                            {crc:6.1f}")
    print(f"  CDR gather + bytes             {encode - crc:6.1f}")
    print(f"  inproc publish (1 subscriber)  {publish:6.1f}")
    print(f"  torso IMU fill + encode        {imu:6.1f}")
    print(f"  virtual remote sample          {remote_sample:6.1f}")
    print(
        f"\nper step: PD {best_us['pd'] - best_us['raw']:.1f} µs over raw mj_step; LowState_ on the wire "
        f"{best_us['pd+publish'] - best_us['pd']:.1f} µs; + torso IMU "
        f"{best_us['pd+publish+imu'] - best_us['pd+publish']:.1f} µs; "
        "work integral + battery/thermal/BMS/truth amortised "
        f"{best_us['mirror'] - best_us['pd+publish+imu']:.1f} µs"
    )
    mirror.close()


def parse_args(argv: list[str] | None = None) -> BenchConfig:
    ap = CliParser(prog="g1bench mirror", description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=20)
    args = ap.parse_args(argv)
    return BenchConfig(steps=args.steps, repeats=args.repeats)


def main(argv: list[str] | None = None) -> int:
    run(parse_args(argv))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
