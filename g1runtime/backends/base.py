"""What every backend gives the control loop, and the wire settings they share.

A backend owns everything that differs between the real robot and the MuJoCo mirror: how the
controller-side `Transport` is opened, the checks before the first command, what else a session
may observe (the mirror's ground truth), and what it must stop at the end. Nothing outside
`g1runtime.backends` asks which kind it has.
"""

from __future__ import annotations

import concurrent.futures
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from firmware_msgs.codec import Record, decode_lowstate
from firmware_msgs.g1_joints import NUM_JOINTS
from g1runtime.backends.single_writer import (
    ForeignWriterGuard,
    Sources,
    StateSourceGuard,
    WriterSession,
    refuse_if_another_writer,
    state_sources,
)
from g1runtime.backends.supervisor import Supervisor, SupervisorConfig
from g1runtime.geometry.rotations import tilt_scalar
from g1runtime.runtime.plausibility import PlausibilityLimits, StateBounds, check_imu, check_joints, describe
from g1runtime.runtime.robot_profile import ROBOT, RobotProfile, crc_acceptable
from g1runtime.transport import Role, Topic, Transport, open_transport


class PreflightError(RuntimeError):
    """A check before the first command failed: nothing was sent."""


@dataclass(frozen=True, kw_only=True)
class WireConfig:
    """How to reach the robot (or mirror)."""

    transport: str = "dds"
    """"dds" (the robot's own) or "zenoh" (e.g. through a zenoh–DDS bridge)."""
    iface: str | None = None
    """DDS network interface; required for the real robot (its NIC on 192.168.123.x)."""
    domain: int | None = None
    """DDS domain id: 0 on the real robot; the mirror gets a private one when None."""
    zenoh_connect: tuple[str, ...] = ()
    zenoh_listen: tuple[str, ...] = ()
    zenoh_mode: str = "peer"

    def __post_init__(self):
        if self.transport not in ("dds", "zenoh"):
            raise ValueError(f"transport must be 'dds' or 'zenoh', got '{self.transport}'")


@dataclass(frozen=True)
class SessionExtras:
    """What a backend adds to a session beyond the controller's transport."""

    telemetry_source: Transport
    """Where telemetry reads robot state (the controller's transport, or a monitor of the mirror)."""
    sim_scene: bool = False
    """Whether the telemetry can draw the simulated scene (ground truth exists)."""
    summary: Callable[[], dict] | None = None
    """Extra facts for the run summary (the mirror's seat statistics), read at the end."""
    guards: tuple = ()
    """Loop guards of the session (`ControlLoop(guards=...)`): the single-writer check."""
    hooks: tuple = ()
    """Loop hooks of the session (`ControlLoop(hooks=...)`): the supervisor's heartbeat."""


class Backend(Protocol):
    """One kind of robot behind the transport: `open` → `preflight` → `extras` → … → `close`."""

    name: str
    """"real" or "mujoco": for logs and summaries only, never for decisions outside the backend."""

    def open(self) -> Transport: ...

    def preflight(
        self,
        transport: Transport,
        *,
        confirm: Callable[[str], bool],
        needs_torso_imu: bool = False,
        max_tilt_rad: float | None = None,
    ) -> dict:
        """Checks before the first command; facts for the log. Raises PreflightError.

        The start state must be plausible and tilted at most `max_tilt_rad` (when given), whatever
        the operator confirms."""
        ...

    def monitor(self) -> Transport:
        """A read-only endpoint on the same wire (for loggers)."""
        ...

    def extras(self, transport: Transport) -> SessionExtras: ...

    def close(self) -> None: ...

    def __enter__(self) -> Backend: ...

    def __exit__(self, *exc) -> None: ...


SUPERVISOR_START_S = 30.0
"""How long the pre-flight's end waits for the supervisor process to be up."""


class WireBackend:
    """Shared plumbing: the transport opened with this backend's wire settings and tagged with the
    session (`single_writer`), the single-writer check, the supervisor, everything closed at the end."""

    name = ""
    writer_settle_s = 0.5
    """Discovery time allowed after our endpoint opened before "nobody else writes" is believed."""

    def __init__(self, wire: WireConfig, supervisor: SupervisorConfig):
        self.wire = wire
        self.session = WriterSession.new()
        self.supervisor_config = supervisor
        self._wire_kwargs: dict = {}
        self._transport: Transport | None = None
        self._opened_at = 0.0
        self._monitors: list[Transport] = []
        self._supervisor: Supervisor | None = None
        self._supervisor_start: concurrent.futures.ThreadPoolExecutor | None = None
        self._supervisor_future: concurrent.futures.Future[Supervisor] | None = None
        self._state_sources: Sources | None = None
        """Who wrote each state topic at the pre-flight (`single_writer.state_sources`)."""

    def _open(self) -> Transport:
        """The controller's transport, and the supervisor starting beside it while the pre-flight runs:
        spawning a process takes a good part of a second, which must not lie between the pre-flight and
        the first command (a simulator's G1 slumps until then). Spawned from a helper thread: a signal
        that lands in the main thread's fork (its at-fork hooks) would be swallowed there, and Ctrl-C
        during the pre-flight must interrupt it. Unarmed — no heartbeat yet — it sends nothing, ever."""
        self._transport = open_transport(
            self.wire.transport, Role.CONTROLLER, tag=self.session.tag("loop"), **self._wire_kwargs
        )
        self._opened_at = time.monotonic()
        if self.supervisor_config.enabled and self._supervisor_start is None:
            self._supervisor_start = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="supervisor-spawn")
            self._supervisor_future = self._supervisor_start.submit(
                Supervisor.start,
                transport=self.wire.transport,
                wire=self._other_endpoint_kwargs(),
                tag=self.session.tag("supervisor"),
                config=self.supervisor_config,
            )
        return self._transport

    def _started_supervisor(self) -> Supervisor | None:
        """The supervisor once its spawn finished (PreflightError if it could not start)."""
        if self._supervisor is None and self._supervisor_future is not None:
            future, self._supervisor_future = self._supervisor_future, None
            try:
                self._supervisor = future.result(timeout=SUPERVISOR_START_S)
            except (RuntimeError, concurrent.futures.TimeoutError) as exc:
                raise PreflightError(f"the controller-death supervisor did not start: {exc}") from exc
        return self._supervisor

    def _other_endpoint_kwargs(self) -> dict:
        kwargs = dict(self._wire_kwargs)
        kwargs.pop("listen", None)  # only one endpoint may listen on a given port
        return kwargs

    def monitor(self) -> Transport:
        monitor = open_transport(
            self.wire.transport, Role.MONITOR, tag=self.session.tag("monitor"), **self._other_endpoint_kwargs()
        )
        self._monitors.append(monitor)
        return monitor

    def check_single_writer(self, transport: Transport) -> None:
        """PreflightError naming the other writer of rt/lowcmd, or the second writer of a state topic."""
        try:
            refuse_if_another_writer(transport, self.session, opened_at=self._opened_at, settle_s=self.writer_settle_s)
            self._state_sources = state_sources(transport, self.session)
        except RuntimeError as exc:
            raise PreflightError(str(exc)) from None

    def session_parts(self, transport: Transport) -> dict:
        """The guards and hooks every session gets (SessionExtras fields): the single-writer guards, the
        supervisor's heartbeat."""
        hooks: tuple = ()
        supervisor = self._started_supervisor()
        if supervisor is not None:
            hooks = (supervisor.beat,)
        sources = self._state_sources if self._state_sources is not None else state_sources(transport, self.session)
        guards = (ForeignWriterGuard(transport, self.session), StateSourceGuard(transport, self.session, sources))
        return {"guards": guards, "hooks": hooks}

    @property
    def supervisor_process(self):
        return self._supervisor.process if self._supervisor is not None else None

    def extras(self, transport: Transport) -> SessionExtras:
        return SessionExtras(telemetry_source=transport, **self.session_parts(transport))

    def close(self) -> None:
        if self._supervisor_start is not None:  # a spawn in flight (a refused pre-flight): let it finish, then stop it
            self._supervisor_start.shutdown(wait=True)
            self._supervisor_start = None
            if self._supervisor_future is not None and self._supervisor_future.exception() is None:
                self._supervisor = self._supervisor_future.result()
            self._supervisor_future = None
        if self._supervisor is not None:
            self._supervisor.close()
            self._supervisor = None
        for monitor in self._monitors:
            monitor.close()
        self._monitors.clear()
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def wait_for_state(transport: Transport, timeout_s: float, profile: RobotProfile = ROBOT) -> Record:
    """The first valid LowState_ (CRC, or crc 0 where `profile` allows it) as decoded fields, or PreflightError."""
    deadline = time.monotonic() + timeout_s
    seq, bad, zero = 0, 0, 0
    while time.monotonic() < deadline:
        sample = transport.wait_newer(Topic.LOWSTATE, seq, min(0.2, max(deadline - time.monotonic(), 0)))
        if sample is None:
            continue
        seq = sample.seq
        rec = decode_lowstate(sample.data)
        if crc_acceptable(rec, profile):
            return rec
        bad += 1
        zero += int(rec["crc"]) == 0
    if bad and zero == bad:
        raise PreflightError(
            f"every LowState_ on {Topic.LOWSTATE.value} ({bad} in {timeout_s:g} s) carries crc = 0: a G1 always "
            "fills it, Unitree's simulator (unitree_mujoco) leaves it unset; if this is unitree_mujoco, pass "
            "--robot-profile unitree_mujoco (loopback, its domain); nothing was sent"
        )
    raise PreflightError(
        f"no valid LowState_ on {Topic.LOWSTATE.value} within {timeout_s:g} s ({bad} with a bad CRC); "
        "check the interface, the domain id, and that the robot (or mirror) is on; nothing was sent"
    )


def check_start_state(
    rec: Record, *, max_tilt_rad: float | None, limits: PlausibilityLimits = PlausibilityLimits()
) -> float:
    """The start state's pelvis tilt (degrees); PreflightError if it is implausible or tilted too far."""
    bounds = StateBounds.of(limits)
    motors, imu = rec["motor_state"], rec["imu_state"]
    violations = check_joints(
        motors["q"][:NUM_JOINTS], motors["dq"][:NUM_JOINTS], motors["tau_est"][:NUM_JOINTS], bounds
    )
    violations += check_imu(imu["quaternion"], imu["gyroscope"], imu["accelerometer"], bounds, name="pelvis_imu")
    if violations:
        raise PreflightError(
            f"the robot's state is implausible: {describe(violations)}; check the robot (a sensor "
            "or the link may be failing); nothing was sent"
        )
    tilt = float(np.degrees(tilt_scalar(imu["quaternion"])))
    if max_tilt_rad is not None and tilt > np.degrees(max_tilt_rad):
        raise PreflightError(
            f"the robot is tilted {tilt:.1f}° (limit {np.degrees(max_tilt_rad):.1f}°, --max-tilt-deg); "
            "sit it upright on the chair first; nothing was sent"
        )
    return tilt


def check_torso_imu(transport: Transport, timeout_s: float) -> None:
    if transport.wait_newer(Topic.SECONDARY_IMU, 0, timeout_s) is None:
        raise PreflightError(
            f"the policy observes the torso IMU but nothing arrives on {Topic.SECONDARY_IMU.value}; if this "
            'robot does not publish it, set angular_velocity_source = "torso_from_pelvis" in the policy '
            "spec (computed from the pelvis IMU and the waist joints); nothing was sent"
        )
