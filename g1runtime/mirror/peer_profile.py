"""The mirror playing a peer other than the G1: Unitree's own Python simulator (unitree_mujoco).

`g1sim --peer-profile unitree_mujoco` reproduces what a controller meets against
unitree_mujoco's simulate_python with the G1 29-DoF (facts §2), so the tests cover that path
without fetching it: LowState_ with crc = 0, tick = 0 and mode_machine = 0 at 200 Hz, no
rt/secondary_imu, no motion-switcher RPC answer, and the PD torque computed once per LowCmd_ —
on the state of the last physics step (5 ms) — and then held until the next one, also after
the controller stops. Held torques make a physics catch-up burst (after a stall of this busy VM)
a torque held for the whole stall, so the mirror then falls behind real time instead, as
unitree_mujoco does when it is slow. The robot-side checks of LowCmd_ (CRC, mode_machine) stay: the
runtime sends valid ones either way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from g1runtime.sim.motors import MotorCommand
from g1runtime.sim.physics import SeatedG1Sim


@dataclass(frozen=True, kw_only=True)
class PeerQuirks:
    """How the mirror's wire differs from the G1's (all False/True: the G1 itself)."""

    zero_crc: bool = False
    """LowState_.crc left 0."""
    frozen_tick: bool = False
    """LowState_.tick left 0."""
    torso_imu: bool = True
    """Publish rt/secondary_imu."""
    motion_switcher: bool = True
    """Answer the motion-switcher RPC."""
    held_torque: bool = False
    """Compute τ = τ_ff + kp(q* − q) + kd(dq* − dq) once per LowCmd_ and hold it (no PD between commands)."""


ROBOT_QUIRKS = PeerQuirks()

UNITREE_MUJOCO_QUIRKS = PeerQuirks(
    zero_crc=True, frozen_tick=True, torso_imu=False, motion_switcher=False, held_torque=True
)

PEER_PROFILES: dict[str, tuple[PeerQuirks, dict]] = {
    "unitree_mujoco": (UNITREE_MUJOCO_QUIRKS, {"state_rate_hz": 200.0, "mode_machine": 0}),
}
"""Name → (quirks, the MirrorConfig fields it sets)."""


class HeldTorque:
    """Turns an accepted command into the torque it asks for *now*, held as a pure feed-forward."""

    def __init__(self, q_sensor: np.ndarray, dq_sensor: np.ndarray, effort_limit_nm: np.ndarray):
        """Views of the joint position/velocity sensors (29,), motor order, and the (29,) torque limits."""
        self._q, self._dq = q_sensor, dq_sensor
        self._limit = np.asarray(effort_limit_nm, dtype=np.float64)
        self._zeros = np.zeros_like(self._limit)

    def __call__(self, cmd: MotorCommand) -> MotorCommand:
        # unitree_mujoco ignores MotorCmd_.mode: a disabled motor gets its torque too.
        tau = cmd.tau_nm + cmd.kp * (cmd.q_rad - self._q) + cmd.kd * (cmd.dq_rad_s - self._dq)
        tau = np.clip(tau, -self._limit, self._limit)  # the actuators' ctrlrange
        return MotorCommand(
            q_rad=self._zeros,
            dq_rad_s=self._zeros,
            tau_nm=tau,
            kp=self._zeros,
            kd=self._zeros,
            mode=np.ones_like(cmd.mode),
        )


def held_torque_of(sim: SeatedG1Sim, quirks: PeerQuirks) -> HeldTorque | None:
    """The command transform for `sim` when the peer holds torques (on the current qpos/qvel), else None."""
    if not quirks.held_torque:
        return None
    ix = sim.index
    return HeldTorque(sim.data.qpos[ix.joint_qpos], sim.data.qvel[ix.joint_dof], ix.effort_limit_nm)
