"""The real G1: its named network interface, domain 0, the motion switcher, an operator's yes."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from g1runtime.backends.base import (
    PreflightError,
    WireBackend,
    WireConfig,
    check_start_state,
    check_torso_imu,
    wait_for_state,
)
from g1runtime.backends.stream_check import judge_stream, measure_stream, wait_for_life
from g1runtime.backends.supervisor import SupervisorConfig
from g1runtime.runtime.robot_profile import ROBOT, Freshness, RobotProfile, check_peer_wire
from g1runtime.transport import Transport

log = logging.getLogger(__name__)

LIFE_TIMEOUT_S = 10.0
"""A peer judged fresh by content gets this long for its physics to start before the stream check."""


@dataclass(frozen=True, kw_only=True)
class RealConfig:
    """The robot, and what to check before commanding it."""

    wire: WireConfig = field(default_factory=WireConfig)
    release: bool = False
    """Release an active built-in controller via the motion switcher."""
    assume_yes: bool = False
    """Skip the typed confirmation."""
    state_timeout_s: float = 5.0
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    """The controller-death supervisor."""
    profile: RobotProfile = ROBOT
    """The G1, or a named simulator peer (loopback only) whose stream differs: `robot_profile`."""
    debug_mode: bool = False
    """The operator states that the robot is in debug mode (L2+R2, yellow head LED): a motion switcher
    that does not answer is then expected (debug mode disables Unitree's RPC services) instead of
    refused. Logged, and recorded in the pre-flight facts."""

    def __post_init__(self):
        check_peer_wire(self.profile, transport=self.wire.transport, iface=self.wire.iface, domain=self.wire.domain)
        if self.wire.transport == "dds" and not self.wire.iface:
            raise ValueError(
                "the real robot needs --iface: the network interface on the robot's subnet "
                "(192.168.123.x), e.g. --iface enp3s0; g1run never picks one for you"
            )


class RealBackend(WireBackend):
    """No default interface (never guess a NIC next to a 40 kg robot), domain 0, a fresh valid
    LowState_, the motion switcher checked (refuse while a built-in controller owns the robot unless
    `--release`, then release and verify), and a typed confirmation unless `--yes`."""

    name = "real"

    def __init__(self, config: RealConfig):
        super().__init__(config.wire, config.supervisor)
        self.config = config

    def open(self) -> Transport:
        wire = self.wire
        if wire.transport == "dds":
            self._wire_kwargs = {"iface": wire.iface, "domain": 0 if wire.domain is None else wire.domain}
        else:
            self._wire_kwargs = {
                "mode": wire.zenoh_mode,
                "connect": list(wire.zenoh_connect) or None,
                "listen": list(wire.zenoh_listen) or None,
            }
        return self._open()

    def preflight(
        self,
        transport: Transport,
        *,
        confirm: Callable[[str], bool],
        needs_torso_imu: bool = False,
        max_tilt_rad: float | None = None,
    ) -> dict:
        cfg, profile = self.config, self.config.profile
        for line in profile.relaxations():
            log.warning("robot profile %s: %s", profile.name, line)
        state = wait_for_state(transport, max(cfg.state_timeout_s, profile.first_state_timeout_s), profile)
        self.check_single_writer(transport)
        tilt = check_start_state(state, max_tilt_rad=max_tilt_rad)
        mode_machine = int(state["mode_machine"])
        if mode_machine == 0 and not profile.accept_mode_machine_zero:
            raise PreflightError(
                "LowState_.mode_machine is 0: a G1 reports its hardware variant (4, 5 or 6); 0 is what Unitree's "
                "Python simulator (unitree_mujoco) sends — pass --robot-profile unitree_mujoco if this is it; "
                "nothing was sent"
            )
        facts: dict[str, object] = {"mode_machine": mode_machine, "pelvis_tilt_deg": round(tilt, 1)}
        if not profile.is_robot:
            facts["robot_profile"] = profile.name
        if profile.freshness is Freshness.CONTENT:  # a simulator may publish before its physics runs
            waited = wait_for_life(transport, LIFE_TIMEOUT_S, profile)
            if waited > 0.1:
                log.info(
                    "the state's content began to change %.1f s after the first state (the simulator's "
                    "physics started)",
                    waited,
                )
        stream = measure_stream(transport, profile.stream_window_s, profile)
        facts.update(stream.as_dict())
        log.info(
            "state stream: %.0f Hz over %.2g s, tick %s, content %s; freshness judged by %s",
            stream.rate_hz,
            profile.stream_window_s,
            "advancing" if stream.tick_advances else "not advancing",
            "changing" if stream.content_changes else "frozen",
            profile.freshness.value,
        )
        judge_stream(stream, profile)
        stream_checked = time.monotonic()
        if needs_torso_imu:
            check_torso_imu(transport, cfg.state_timeout_s)
        facts["motion_switcher"] = (
            self._check_motion_switcher(transport) if profile.motion_switcher else f"none (profile {profile.name})"
        )
        if cfg.debug_mode:
            facts["debug_mode"] = "stated by the operator (--debug-mode)"
        if not cfg.assume_yes:
            prompt = (
                f"Robot found: mode_machine={facts['mode_machine']}, pelvis tilt {tilt:.1f}°, "
                f"motion switcher: {facts['motion_switcher']}.\n"
                "The robot must sit on the chair, in debug mode, with people clear of its legs.\n"
                "Type 'seated' to start sending low-level commands: "
            )
            if not confirm(prompt):
                raise PreflightError("not confirmed by the operator; nothing was sent")
        # The waits above (motion switcher: up to 3 s, the operator: longer) leave the first reading
        # old: read the posture again; the loop reads it once more on its first state.
        try:
            again = check_start_state(
                wait_for_state(transport, cfg.state_timeout_s, profile), max_tilt_rad=max_tilt_rad
            )
        except PreflightError as exc:
            raise PreflightError(
                f"posture re-read before the first command (pre-flight read {tilt:.1f}°): {exc}"
            ) from None
        facts["pelvis_tilt_deg_before_start"] = round(again, 1)
        facts["preflight_after_stream_check_ms"] = round(1000.0 * (time.monotonic() - stream_checked), 1)
        return facts

    def _check_motion_switcher(self, transport: Transport) -> str:
        if not transport.supports_rpc:
            log.warning(
                "motion switcher not checked over %s (RPC is DDS only): make sure the robot is in debug mode",
                self.wire.transport,
            )
            return f"not checked ({self.wire.transport})"
        from g1runtime.transport.motion_switcher import MotionSwitcherClient
        from g1runtime.transport.rpc import RpcTimeout

        with MotionSwitcherClient(transport, timeout_s=3.0) as switcher:
            try:
                mode = switcher.check_mode().get("name", "")
            except RpcTimeout:
                if not self.config.debug_mode:
                    raise PreflightError(
                        "the motion switcher did not answer within 3 s, so whether a built-in controller owns the "
                        "motors is unknown: in debug mode (remote L2+R2 from zero-torque, yellow head LED) it is "
                        "silent by design — then say so with --debug-mode; otherwise check --iface and the domain; "
                        "nothing was sent"
                    ) from None
                log.warning(
                    "motion_switcher did not answer; the operator stated debug mode (--debug-mode): no "
                    "built-in controller owns the motors"
                )
                return "no answer (debug mode stated by the operator)"
            if not mode:
                return "released"
            if not self.config.release:
                raise PreflightError(
                    f"the built-in controller '{mode}' owns the robot; put it in debug mode with the remote "
                    "(L2+R2), or pass --release to release it through the motion switcher"
                )
            for _ in range(5):
                switcher.release_mode()
                time.sleep(1.0)
                mode = switcher.check_mode().get("name", "")
                if not mode:
                    log.info("released the built-in controller")
                    return "released by g1run"
            raise PreflightError(f"the built-in controller '{mode}' is still active after ReleaseMode")
