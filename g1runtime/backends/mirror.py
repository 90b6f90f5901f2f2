"""The MuJoCo mirror (`g1sim`) as a separate process on loopback, behind the same wire.

It gets a private DDS domain (or a private zenoh port), so the dry run exercises the real wire;
it is stopped with the session. An evaluator can instead run the mirror in-process
(`g1runtime.mirror.node`).
"""

from __future__ import annotations

import logging
import socket
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from g1runtime.backends.base import (
    PreflightError,
    SessionExtras,
    WireBackend,
    WireConfig,
    check_start_state,
    check_torso_imu,
    wait_for_state,
)
from g1runtime.backends.supervisor import SupervisorConfig
from g1runtime.system.process import spawn, stop_process
from g1runtime.transport import Topic, Transport
from g1runtime.transport.dds_domains import private_domain

log = logging.getLogger(__name__)

MIRROR_NICE = -10
"""The mirror stands in for a robot that has a computer of its own: where allowed (root or
CAP_SYS_NICE) it runs at a higher priority than ordinary processes, so a busy host starves it less
often (a starved mirror is a silent robot to the watchdog)."""


@dataclass(frozen=True, kw_only=True)
class MirrorConfig:
    """The simulated robot on the chair."""

    wire: WireConfig = field(default_factory=WireConfig)
    headless: bool = True
    """No viewer window."""
    sim_args: tuple[str, ...] = ()
    """Extra `g1sim` arguments (pose, seed, remote script…)."""
    lockstep: bool = False
    """Advance one control period per command (faster than real time)."""
    state_timeout_s: float = 20.0
    """The mirror builds its model first: a first state takes longer than on the robot."""
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    """The controller-death supervisor (in lockstep it watches for the loop's death only)."""


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class MirrorBackend(WireBackend):
    name = "mujoco"

    def __init__(self, config: MirrorConfig):
        supervisor = config.supervisor
        if config.lockstep and supervisor.lapse_s is not None:
            supervisor = replace(supervisor, lapse_s=None)  # lockstep waits on the mirror: no heartbeat rate
        super().__init__(config.wire, supervisor)
        self.config = config
        self._sim: subprocess.Popen | None = None

    def open(self) -> Transport:
        self._start_mirror()
        return self._open()

    def _start_mirror(self) -> None:
        cfg, wire = self.config, self.wire
        cmd = [sys.executable, "-m", "g1runtime.cli.sim", "--transport", wire.transport]
        if wire.transport == "dds":
            domain = private_domain() if wire.domain is None else wire.domain
            iface = wire.iface or "lo"
            cmd += ["--iface", iface, "--domain", str(domain)]
            self._wire_kwargs = {"iface": iface, "domain": domain}
        else:
            endpoint = f"tcp/127.0.0.1:{_free_tcp_port()}"
            cmd += ["--zenoh-listen", endpoint]
            self._wire_kwargs = {"mode": "peer", "connect": [endpoint]}
        if cfg.headless:
            cmd.append("--headless")
        if cfg.lockstep:
            cmd.append("--lockstep")
        cmd += list(cfg.sim_args)
        log.info("starting the MuJoCo mirror: %s", " ".join(cmd[1:]))
        self._sim = spawn(cmd, nice=MIRROR_NICE)

    def preflight(
        self,
        transport: Transport,
        *,
        confirm: Callable[[str], bool],
        needs_torso_imu: bool = False,
        max_tilt_rad: float | None = None,
    ) -> dict:
        if self._sim is not None and self._sim.poll() is not None:
            raise PreflightError(f"the MuJoCo mirror exited at start (status {self._sim.returncode})")
        timeout = self.config.state_timeout_s
        state = wait_for_state(transport, timeout)
        self.check_single_writer(transport)
        tilt = check_start_state(state, max_tilt_rad=max_tilt_rad)
        if needs_torso_imu:
            check_torso_imu(transport, timeout)
        return {"mode_machine": int(state["mode_machine"]), "pelvis_tilt_deg": round(tilt, 1)}

    def extras(self, transport: Transport) -> SessionExtras:
        from g1runtime.mirror.truth_stats import LegStats, SeatStats

        seat_stats = SeatStats()
        legs = LegStats(seat_stats)
        monitor = self.monitor()
        monitor.add_listener(Topic.SIM_TRUTH, seat_stats.on_sample)
        parts = self.session_parts(transport)
        parts["hooks"] = (*parts["hooks"], legs.on_tick)
        return SessionExtras(
            telemetry_source=monitor,
            sim_scene=True,
            summary=lambda: {**seat_stats.summary(), "legs": legs.summary()},
            **parts,
        )

    @property
    def mirror_process(self) -> subprocess.Popen | None:
        return self._sim

    def close(self) -> None:
        super().close()
        sim, self._sim = self._sim, None
        if sim is not None:
            stop_process(sim, timeout_s=5.0)
