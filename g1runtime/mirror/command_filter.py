"""Which LowCmd_ samples reach the simulated motor drivers, decided as the real G1 decides.

Commands, as the robot treats them. Every LowCmd_ sample is decoded (a transport listener, so
none is missed behind keep-last-1) and, in this order:
* wrong size/header → ignored, `commands_malformed`;
* CRC mismatch → ignored, `commands_bad_crc`;
* `mode_pr != 0` (AB/parallel ankle mode is not simulated) → ignored, `commands_ab_mode`;
* `mode_machine` other than the robot's → ignored, `commands_wrong_mode_machine` — the real G1
  ignores these *silently* (facts §1.5), the mirror logs why (rate-limited);
* a built-in motion mode still active (`builtin_mode`, until ReleaseMode) → ignored,
  `commands_builtin_mode` (the mirror has no built-in controller, so the motors keep the last
  good command — initially a hold of the start pose, or disabled with `hold_start_pose=False`);
* NaN/inf, mode not 0/1, gains or τ_ff beyond sane bounds → the motor driver rejects it,
  `commands_rejected`.
The motors always run on the last good command; a re-sent identical command is recognised by its
bytes and not re-validated.
Every ignored kind is logged, rate-limited (first, then every 500th).
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from firmware_msgs.codec import WireFormatError, decode_lowcmd
from g1runtime.mirror.config import MirrorCounts
from g1runtime.mirror.wire import motor_block_bytes, motor_command_of
from g1runtime.sim.motors import MotorCommand, MotorDriver

logger = logging.getLogger(__name__)


class CommandFilter:
    """The robot's acceptance chain for LowCmd_, counting into the mirror's `MirrorCounts`."""

    def __init__(
        self,
        driver: MotorDriver,
        counts: MirrorCounts,
        *,
        mode_machine: int,
        builtin_mode: Callable[[], str],
        transform: Callable[[MotorCommand], MotorCommand] | None = None,
    ):
        """`builtin_mode()`: the built-in motion mode owning the robot now ("" = released).

        `transform`: what the drivers run instead of an accepted command (a peer that computes the
        torque once per command, `peer_profile.HeldTorque`); every sample is then applied afresh."""
        self._transform = transform
        self._driver = driver
        self._counts = counts
        self._mode_machine = mode_machine
        self._builtin_mode = builtin_mode
        self._last_block: bytes | None = None
        self._warned: dict[str, int] = {}

    def reset(self) -> None:
        """Forget the running command's bytes (the sim was reset: the next command is validated again)."""
        self._last_block = None

    def _warn(self, kind: str, message: str, *args: object) -> None:
        n = self._warned.get(kind, 0) + 1
        self._warned[kind] = n
        if n == 1 or n % 500 == 0:
            logger.warning(message + " (%d so far)", *args, n)

    def handle(self, data: bytes) -> None:
        """One LowCmd_ sample: counted, and submitted to the motor drivers if the robot would take it."""
        c = self._counts
        c.received += 1
        try:
            rec = decode_lowcmd(data)
        except WireFormatError as exc:
            c.malformed += 1
            self._warn("malformed", "LowCmd_ ignored: %s", exc)
            return
        if not rec.crc_ok:
            c.bad_crc += 1
            self._warn("crc", "LowCmd_ ignored: CRC mismatch (set crc last, over the zero-padded C image)")
            return
        if int(rec["mode_pr"]) != 0:
            c.ab_mode += 1
            self._warn(
                "mode_pr",
                "LowCmd_ ignored: mode_pr=%d (AB/parallel mode is not simulated; send 0 = PR)",
                int(rec["mode_pr"]),
            )
            return
        mode_machine = int(rec["mode_machine"])
        if mode_machine != self._mode_machine:
            c.wrong_mode_machine += 1
            self._warn(
                "mode_machine",
                "LowCmd_ ignored: mode_machine=%d but this robot reports %d; the real "
                "G1 ignores such commands silently — echo LowState_.mode_machine",
                mode_machine,
                self._mode_machine,
            )
            return
        mode_name = self._builtin_mode()
        if mode_name:
            c.builtin_mode += 1
            self._warn(
                "builtin",
                "LowCmd_ ignored: built-in motion mode %r owns the robot; release it with "
                "the motion switcher (ReleaseMode) first",
                mode_name,
            )
            return
        block = motor_block_bytes(rec)
        if block == self._last_block and self._transform is None:
            c.applied += 1
            return
        cmd = motor_command_of(rec)
        if self._transform is not None:
            cmd = self._transform(cmd)
        if self._driver.submit(cmd):
            c.applied += 1
            self._last_block = block
        else:
            c.rejected += 1
