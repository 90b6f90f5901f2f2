#!/usr/bin/env python3
"""Dry run of the paper's stationary power comparison against the MuJoCo mirror — a SIMULATION.

For each posture it runs the real pieces over real DDS on loopback (a private domain each):
`g1run --backend mujoco --lockstep` with a hold policy (it starts `g1sim` with the matching
pose), and `g1power log --time-source sim` recording the mirror's BmsState_ for `--duration`
seconds of simulated time once the hold has settled; then `g1power compare standing seated`.

    standing: policies/standing_hold.onnx (legs + waist kp 400, kd 4), mirror pose stood_beside
    seated:   policies/seated_hold.onnx   (mjlab gains),               mirror pose seated

Why lockstep: in real time the mirror's physics runs with the motors off until the first
command, and a standing robot falls before g1run has connected; in lockstep nothing moves before
the first command, and the 0.5 s gain ramp catches it. Lockstep also runs ~10x faster than real
time here, so the `g1power log` clock is the mirror's simulated time, not the wall clock.

The numbers come from `g1runtime.sim.battery` — a model calibrated *roughly* to the paper's two
means — driven by simulated joint torques. They say that the pipeline measures what the model
produces; they are not a measurement of a robot.

    python tools/power_dry_run.py [--duration 60] [--settle 10] [--out runs/power_dry_run] [--domain N]
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from firmware_msgs.codec import TRUTH
from g1runtime.commandline.options import POSITIVE_S, CliParser, WireOptions, add_dds_options, number
from g1runtime.commandline.signals import terminate_as_interrupt
from g1runtime.policy import POLICIES_DIR
from g1runtime.system.process import spawn, stop_process
from g1runtime.transport import Role, Topic, open_transport


@dataclass(frozen=True, kw_only=True)
class Posture:
    """One arm of the comparison."""

    label: str
    policy: Path
    pose: str
    """g1sim --pose."""


POSTURES = (
    Posture(label="standing", policy=POLICIES_DIR / "standing_hold.onnx", pose="stood_beside"),
    Posture(label="seated", policy=POLICIES_DIR / "seated_hold.onnx", pose="seated"),
)


class TruthWatch:
    """Latest simulated time and pelvis height from sim/truth (listener; the tool's own monitor)."""

    def __init__(self):
        self._lock = threading.Lock()
        self.time_s = -1.0
        self.pelvis_z: list[tuple[float, float]] = []

    def on_sample(self, sample) -> None:
        rec = TRUTH.decode(sample.data)
        with self._lock:
            self.time_s = float(rec["time_s"])
            self.pelvis_z.append((self.time_s, float(rec["pelvis_pos_m"][2])))

    def z_between(self, t0: float, t1: float) -> tuple[float, float]:
        with self._lock:
            z = [v for t, v in self.pelvis_z if t0 <= t <= t1]
        return (float(np.min(z)), float(np.max(z))) if z else (float("nan"), float("nan"))


def run_posture(p: Posture, *, out: Path, duration_s: float, settle_s: float, wire: WireOptions) -> dict:
    domain, iface = wire.resolved_domain(), wire.iface
    py = sys.executable
    summary_path = out / f"{p.label}_g1run.json"
    g1run_cmd = [
        py,
        "-m",
        "g1runtime.cli.run",
        "--backend",
        "mujoco",
        "--lockstep",
        "--iface",
        iface,
        "--domain",
        str(domain),
        "--headless",
        "--policy",
        str(p.policy),
        "--autostart",
        "--ramp-s",
        "0.5",
        "--duration",
        str(settle_s + duration_s + 600.0),
        "--summary",
        str(summary_path),
        "--sim-arg=--pose",
        f"--sim-arg={p.pose}",
        "--sim-arg=--gamepad",
        "--sim-arg=none",
    ]
    watch = TruthWatch()
    print(
        f"[{p.label}] g1run + g1sim (pose {p.pose}, policy {p.policy.name}) on dds {iface} domain {domain}", flush=True
    )
    with open_transport("dds", Role.MONITOR, iface=iface, domain=domain) as monitor:
        monitor.add_listener(Topic.SIM_TRUTH, watch.on_sample)
        run = spawn(g1run_cmd, stdout=(out / f"{p.label}_g1run.log").open("w"), stderr=subprocess.STDOUT)
        try:
            deadline = time.monotonic() + 120.0
            while watch.time_s < settle_s:
                if run.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(
                        f"[{p.label}] the hold never reached {settle_s:g} s of simulated time "
                        f"(g1run status {run.poll()}); see {out / (p.label + '_g1run.log')}"
                    )
                time.sleep(0.05)
            log_cmd = [
                py,
                "-m",
                "g1runtime.cli.power",
                "log",
                "--time-source",
                "sim",
                "--duration",
                str(duration_s),
                "--label",
                p.label,
                "-o",
                str(out / f"{p.label}.csv"),
                "--iface",
                iface,
                "--domain",
                str(domain),
                "--first-sample-timeout",
                "30",
            ]
            t_start = watch.time_s
            logger = spawn(log_cmd, stdin=subprocess.DEVNULL)
            try:
                logged = logger.wait()
            finally:
                stop_process(logger, timeout_s=5.0)
            t_end = watch.time_s
        finally:
            stop_process(run, timeout_s=30.0)
    if logged != 0:
        raise RuntimeError(f"[{p.label}] g1power log failed with status {logged}")
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    during = [f for f in summary.get("faults", []) if f["t"] <= t_end]
    z_lo, z_hi = watch.z_between(t_start, t_end)
    return {
        "label": p.label,
        "domain": domain,
        "window_sim_s": [round(t_start, 2), round(t_end, 2)],
        "pelvis_z_m": [round(z_lo, 3), round(z_hi, 3)],
        "faults_during_logging": during,
        "faults_after_logging": len(summary.get("faults", [])) - len(during),
    }


def main(argv: list[str] | None = None) -> int:
    ap = CliParser("power_dry_run.py", __doc__)
    ap.add_argument(
        "--duration", type=POSITIVE_S, default=60.0, help="simulated seconds logged per posture (paper: 60)"
    )
    ap.add_argument("--settle", type=POSITIVE_S, default=10.0, help="simulated seconds of hold before logging starts")
    ap.add_argument(
        "--battery-wh",
        type=number(lo=0.0, lo_open=True, unit="Wh"),
        default=421.2,
        help="pack energy for the runtime extrapolation",
    )
    add_dds_options(ap.add_argument_group("wire (DDS; it starts its own mirror per posture)"), own_mirror=True)
    ap.add_argument(
        "--attempts",
        type=number(lo=1, hi=20, integer=True),
        default=2,
        help="runs per posture if the hold falls while logging (seen once in ~10 runs under CPU load, "
        "when g1run counted more lockstep ticks than the mirror received commands; every "
        "attempt is reported and a failed one's files are kept as *_attemptN*)",
    )
    ap.add_argument("--out", type=Path, default=Path("runs/power_dry_run"), help="output folder")
    args = ap.parse_args(argv)
    wire = WireOptions(iface=args.iface, domain=args.domain)
    args.out.mkdir(parents=True, exist_ok=True)
    print("SIMULATION: MuJoCo mirror + g1runtime.sim.battery model, not a measurement of a robot.\n", flush=True)
    checks = []
    for p in POSTURES:
        for attempt in range(1, args.attempts + 1):
            check = run_posture(p, out=args.out, duration_s=args.duration, settle_s=args.settle, wire=wire)
            check["attempt"] = attempt
            if not check["faults_during_logging"]:
                break
            first = check["faults_during_logging"][0]
            print(
                f"[{p.label}] attempt {attempt}: the hold fell ({first['kind']} at {first['t']} s simulated: "
                f"{first['detail']}); {'retrying' if attempt < args.attempts else 'giving up'}",
                flush=True,
            )
            if attempt < args.attempts:
                for name in (f"{p.label}.csv", f"{p.label}_g1run.json", f"{p.label}_g1run.log"):
                    if (args.out / name).exists():
                        stem, _, ext = name.partition(".")
                        (args.out / name).rename(args.out / f"{stem}_attempt{attempt}.{ext}")
        checks.append(check)
    for c in checks:
        (t0, t1), (z0, z1) = c["window_sim_s"], c["pelvis_z_m"]
        print(
            f"[{c['label']}] (attempt {c['attempt']}) logger ran over sim t {t0}..{t1} s, pelvis z {z0}..{z1} m, "
            f"faults while logging: {len(c['faults_during_logging'])} "
            f"(after: {c['faults_after_logging']}, the stop sequence damps the motors)"
        )
    print()
    compare = spawn(
        [
            sys.executable,
            "-m",
            "g1runtime.cli.power",
            "compare",
            str(args.out / "standing.csv"),
            str(args.out / "seated.csv"),
            "--battery-wh",
            str(args.battery_wh),
            "--plot",
            str(args.out / "power.png"),
            "--json",
            str(args.out / "power.json"),
        ]
    )
    try:
        compare_status = compare.wait()
    finally:
        stop_process(compare, timeout_s=5.0)
    (args.out / "checks.json").write_text(json.dumps(checks, indent=2) + "\n")
    print(
        "\nSIMULATED result (battery model driven by MuJoCo torques) — not the paper's measurement, "
        "not a robot measurement."
    )
    bad = [c["label"] for c in checks if c["faults_during_logging"]]
    if bad:
        print(f"warning: faults while logging in {bad}: the hold did not stay up; the numbers are not a hold")
    return compare_status or (1 if bad else 0)


if __name__ == "__main__":
    try:
        with terminate_as_interrupt():  # SIGTERM unwinds like Ctrl-C: g1run (and its mirror) stopped
            sys.exit(main())
    except KeyboardInterrupt as exc:
        print(f"power_dry_run: interrupted ({exc or 'SIGINT'})", file=sys.stderr)
        sys.exit(130)
