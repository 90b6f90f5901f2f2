"""Before the first tick: the first fresh, plausible LowState_ (and torso IMU), inside the tilt limit.

The loop sends nothing until this has passed; every refusal is a `LoopError` that says what was
missing and that nothing was sent.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from g1runtime.geometry.rotations import tilt_scalar
from g1runtime.runtime.intake import StateIntake
from g1runtime.runtime.loop_types import LoopError
from g1runtime.transport.base import Topic, Transport


def take_first_state(
    transport: Transport,
    intake: StateIntake,
    *,
    timeout_s: float,
    max_tilt_rad: float,
    needs_torso_imu: bool,
    clock: Callable[[], float],
    aborted: Callable[[], str | None],
) -> None:
    """Take the first valid state into `intake` (and the first torso IMU when the policy reads it),
    or LoopError: none within `timeout_s`, the first refused, the robot tilted, an abort."""
    deadline = clock() + timeout_s
    while clock() < deadline and aborted() is None:
        sample = transport.wait_newer(Topic.LOWSTATE, intake.seen_state_seq, min(deadline - clock(), 0.1))
        if sample is None:
            continue
        if intake.take_state():
            _check_start_tilt(intake, max_tilt_rad)
            if needs_torso_imu:
                _take_first_torso_imu(transport, intake, deadline, timeout_s, clock)
            return
        if intake.problem is not None:
            raise LoopError(
                f"the first LowState_ is refused: {intake.problem[0]}: {intake.problem[1]}; nothing was sent"
            )
    if aborted() is not None:
        raise LoopError(f"interrupted ({aborted()}) before the first state; nothing was sent")
    raise LoopError(
        f"no valid LowState_ within {timeout_s:g} s on {Topic.LOWSTATE.value} "
        f"(CRC-rejected: {intake.crc_rejected}); check the interface, the domain id and that the robot "
        "or mirror is running; nothing was sent"
    )


def _check_start_tilt(intake: StateIntake, limit: float) -> None:
    assert intake.measured is not None
    tilt = tilt_scalar(intake.measured.pelvis_quat)
    if tilt > limit:
        raise LoopError(
            f"the robot is tilted {np.degrees(tilt):.1f}° at start (limit {np.degrees(limit):.1f}°, "
            "--max-tilt-deg); sit it upright on the chair; nothing was sent"
        )


def _take_first_torso_imu(
    transport: Transport, intake: StateIntake, deadline: float, timeout_s: float, clock: Callable[[], float]
) -> None:
    while clock() < deadline:
        sample = transport.wait_newer(Topic.SECONDARY_IMU, intake.seen_imu_seq, min(deadline - clock(), 0.1))
        if sample is not None and intake.take_torso_imu():
            return
    raise LoopError(
        f'the policy observes the torso IMU (angular_velocity_source = "torso") but nothing plausible arrived '
        f"on {Topic.SECONDARY_IMU.value} within {timeout_s:g} s; if this robot does not "
        'publish it, set angular_velocity_source = "torso_from_pelvis" in the policy spec (the same '
        "quantity, computed from the pelvis IMU and the waist joints); nothing was sent"
    )
