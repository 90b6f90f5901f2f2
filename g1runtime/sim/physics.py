"""One simulated G1-on-a-chair: MjModel + MjData + SceneIndex + the motor drivers.

Each `SeatedG1Sim` owns its MjData and MotorDriver and nothing global, so many instances can
share one MjModel (read-only) and step in parallel threads (mj_step releases the GIL).

Motors. The drivers' law runs inside MuJoCo's step as the scene's actuators (motors.py): the
sim writes the running command's gains and ctrl into the model and data at each `step(n)` call,
which is then one `mj_step(nstep=n)` call, with no Python per physics step (sims sharing one
MjModel take turns, each writing its own gains before it steps; never step two of them at once
with different gains);
`explicit=True` instead evaluates the law in Python before each physics step (the old path, kept
as the trainer benchmark's reference).

Timing convention. Every physics step first evaluates the motor law on the current q, dq, then
integrates. MuJoCo computes sensors, contacts and body poses in the forward pass *at the start*
of a step, so after `step()` returns, sensordata/contacts/xpos describe the state the last step
started from. `robot_state()` and `truth()` report exactly that snapshot — joint q, dq (from
jointpos/jointvel sensors), the torque applied during that step, IMU readings, poses and
contacts — all consistent with each other, stamped `time_s` = the time of that snapshot (one
physics step, 5 ms, behind `data.time`). The physics itself runs with no lag.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from firmware_msgs.g1_joints import NUM_JOINTS
from g1runtime.geometry.rotations import rpy_scalar, tilt_of_matrix_scalar
from g1runtime.sim.model import SEATED, Pose, SceneConfig, SceneIndex, build_model, set_pose
from g1runtime.sim.motors import (
    MotorCommand,
    MotorDriver,
    clear_actuator_gains,
    integration_gain_caps,
    write_actuators,
)

SEAT_TOUCH_THRESHOLD_N = 1.0
"""Touch-sensor force above which the robot counts as sitting on the seat."""
CONTACT_FORCE_THRESHOLD_N = 1.0
"""Net contact force above which a contact-sensor match counts as contact."""
_DIVERGENCE_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC,
)


class SimulationDivergedError(RuntimeError):
    """MuJoCo found a non-finite or huge state and reset the data; the episode is over."""


@dataclass(frozen=True, kw_only=True)
class RobotState:
    """What the robot's LowState_ reports (plus sim time). Arrays are fresh copies."""

    time_s: float
    """Simulation time of this snapshot."""
    q_rad: np.ndarray
    """(29,) joint positions, motor order."""
    dq_rad_s: np.ndarray
    """(29,) joint velocities."""
    tau_est_nm: np.ndarray
    """(29,) torque the drivers applied (motor-law output, after limits)."""
    pelvis_quat_wxyz: np.ndarray
    """(4,) pelvis IMU orientation in the world."""
    pelvis_gyro_rad_s: np.ndarray
    """(3,) pelvis IMU angular velocity, IMU frame."""
    pelvis_acc_m_s2: np.ndarray
    """(3,) pelvis IMU specific force, IMU frame (+9.81 on z when upright and still)."""
    pelvis_rpy_rad: np.ndarray
    """(3,) roll, pitch, yaw (ZYX) of pelvis_quat_wxyz."""
    torso_quat_wxyz: np.ndarray
    torso_gyro_rad_s: np.ndarray
    torso_acc_m_s2: np.ndarray


@dataclass(frozen=True, kw_only=True)
class GroundTruth:
    """What only a simulator knows: poses, velocities, contacts (world frame unless noted)."""

    time_s: float
    pelvis_pos_m: np.ndarray
    """(3,) pelvis body origin."""
    pelvis_quat_wxyz: np.ndarray
    pelvis_lin_vel_m_s: np.ndarray
    """(3,) pelvis origin velocity."""
    pelvis_ang_vel_rad_s: np.ndarray
    """(3,) pelvis angular velocity, world axes."""
    torso_quat_wxyz: np.ndarray
    chair_base_pos_m: np.ndarray
    """(3,) base frame origin (on the floor under the hub when upright)."""
    chair_base_quat_wxyz: np.ndarray
    chair_base_lin_vel_m_s: np.ndarray
    chair_base_ang_vel_rad_s: np.ndarray
    seat_pos_m: np.ndarray
    """(3,) seat frame origin (hinge, on the hub axis)."""
    seat_quat_wxyz: np.ndarray
    seat_lin_vel_m_s: np.ndarray
    seat_ang_vel_rad_s: np.ndarray
    seat_hinge_rad: float
    """Seat swivel angle relative to the base."""
    seat_contact: bool
    """Any robot geom presses on the seat top (touch sensor over the whole cushion top)."""
    seat_touch_force_n: float
    """Summed normal force on the seat top."""
    seat_force_on_robot_n: np.ndarray
    """(3,) net force the cushion exerts on the robot."""
    pelvis_seat_contact: bool
    """The pelvis body itself touches the cushion."""
    pelvis_seat_force_n: np.ndarray
    """(3,) net force the cushion exerts on the pelvis body."""
    foot_contact: np.ndarray
    """(2,) bool, left/right sole on the floor."""
    foot_normal_force_n: np.ndarray
    """(2,) floor force on each foot, vertical component."""
    foot_tangential_force_n: np.ndarray
    """(2,) floor force on each foot, horizontal magnitude."""
    caster_contact: np.ndarray
    """(5,) bool, each caster on the floor."""
    pelvis_in_seat_xy_m: np.ndarray
    """(2,) pelvis origin relative to the seat origin, seat frame (nominal seated: (−0.06, 0))."""
    torso_tilt_rad: float
    """Angle between the torso's z axis and the world vertical."""
    pelvis_tilt_rad: float
    chair_tilt_rad: float
    """Angle between the chair base's z axis and the world vertical."""


class SeatedG1Sim:
    """A G1 on the caster chair, stepped with the motor law applied every physics step.

    Share `model` and `index` between instances (with the same gains, see module docstring); never
    share a `SeatedG1Sim` between threads. Without `driver`, one is made with the model's gain
    caps (motors.py). `explicit`: the law in Python before each physics step (reference path).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        index: SceneIndex | None = None,
        *,
        driver: MotorDriver | None = None,
        explicit: bool = False,
    ) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.index = index if index is not None else SceneIndex.from_model(model)
        self.explicit = explicit
        if driver is None:
            armature = model.dof_armature[self.index.joint_dof]
            kp_cap, kd_cap = integration_gain_caps(armature, self.index.timestep_s)
            driver = MotorDriver(kp_cap=kp_cap, kd_cap=kd_cap)
        self.driver = driver
        self._snapshot_time_s = 0.0
        self._divergence_count = 0
        if not (
            isinstance(self.index.joint_qpos, slice)
            and isinstance(self.index.joint_dof, slice)
            and isinstance(self.index.actuators, slice)
        ):
            raise ValueError(
                "SeatedG1Sim needs the 29 joints and motors contiguous in motor order "
                "(build the model with g1runtime.sim.model.build_model)"
            )
        # Views into MjData (slices, not copies): the hot loop reads and writes them in place.
        self._joint_q = self.data.qpos[self.index.joint_qpos]
        self._joint_dq = self.data.qvel[self.index.joint_dof]
        self._ctrl = self.data.ctrl[self.index.actuators]
        self._biasprm = self.model.actuator_biasprm[self.index.actuators]
        self._force = self.data.actuator_force[self.index.actuators]
        if explicit:
            clear_actuator_gains(self._biasprm)
        self.reset()

    @classmethod
    def from_config(cls, cfg: SceneConfig | None = None, *, driver: MotorDriver | None = None) -> SeatedG1Sim:
        """Build a model for `cfg` and one simulator on it."""
        return cls(build_model(cfg), driver=driver)

    @property
    def timestep_s(self) -> float:
        return self.index.timestep_s

    @property
    def time_s(self) -> float:
        """Physics time (`data.time`); snapshots lag it by one step."""
        return float(self.data.time)

    def reset(
        self,
        pose: Pose = SEATED,
        rng: np.random.Generator | None = None,
        *,
        joint_noise_rad: float = 0.02,
        command: MotorCommand | None = None,
        chair_xy_m: tuple[float, float] = (0.0, 0.0),
        chair_yaw_rad: float = 0.0,
    ) -> None:
        """Put the robot in `pose` (chair upright at `chair_xy_m`), velocities zero, time 0.

        With `rng`, joint positions get uniform noise of ±joint_noise_rad (clipped to the joint
        range). The drivers are reset (counters cleared) and then run `command`, or stay disabled
        if None. Everything is placed so nothing starts in penetration (model.set_pose).
        """
        q = pose.joint_array()
        if rng is not None and joint_noise_rad > 0.0:
            q = q + rng.uniform(-joint_noise_rad, joint_noise_rad, NUM_JOINTS)
            q = np.clip(q, self.index.joint_range_rad[:, 0], self.index.joint_range_rad[:, 1])
        set_pose(
            self.model, self.data, self.index, pose, joint_pos_rad=q, chair_xy_m=chair_xy_m, chair_yaw_rad=chair_yaw_rad
        )
        self.driver.reset()
        if command is not None and not self.driver.submit(command):
            raise ValueError(f"reset command rejected: {self.driver.last_rejection}")
        # The snapshot (sensors, tau_est) includes the torque the drivers apply from the start.
        self._write_command()
        mujoco.mj_forward(self.model, self.data)
        self._snapshot_time_s = float(self.data.time)
        self._divergence_count = self._count_divergence_warnings()

    def _count_divergence_warnings(self) -> int:
        warning = self.data.warning
        return sum(int(warning[w].number) for w in _DIVERGENCE_WARNINGS)

    def _write_command(self) -> None:
        """Bring the actuators up to the driver's running command (every step call: three small copies,
        so sims sharing a model never run on each other's gains)."""
        if self.explicit:
            self.driver.torque_into(self._joint_q, self._joint_dq, self._ctrl)
            return
        write_actuators(self.driver.active, self._biasprm, self._ctrl)

    def step(self, n_substeps: int = 1) -> None:
        """Advance `n_substeps` physics steps, the motor law evaluated in each.

        Raises SimulationDivergedError if MuJoCo met a bad qpos/qvel/qacc (it then resets the
        data to the model's default pose; call `reset()` before stepping on).
        """
        if n_substeps < 1:
            raise ValueError(f"step: n_substeps={n_substeps}; expected >= 1")
        model, data, driver = self.model, self.data, self.driver
        if self.explicit:
            q, dq, ctrl = self._joint_q, self._joint_dq, self._ctrl
            for _ in range(n_substeps):
                driver.torque_into(q, dq, ctrl)
                mujoco.mj_step(model, data)
        else:
            self._write_command()
            mujoco.mj_step(model, data, n_substeps)
        self._snapshot_time_s = float(data.time) - self.index.timestep_s
        count = self._count_divergence_warnings()
        if count != self._divergence_count:
            self._divergence_count = count
            raise SimulationDivergedError(
                f"MuJoCo reported a non-finite or huge state (bad qpos/qvel/qacc) near t={data.time:.3f} s "
                "and reset the data; call reset() before stepping again (check the command and the solver settings)"
            )

    def set_external_wrench(
        self, body_id: int, force_n: Sequence[float] = (0.0, 0.0, 0.0), torque_nm: Sequence[float] = (0.0, 0.0, 0.0)
    ) -> None:
        """Apply a world-frame force (at the body's centre of mass) and torque until changed."""
        self.data.xfrc_applied[body_id, :3] = force_n
        self.data.xfrc_applied[body_id, 3:] = torque_nm

    def robot_state(self) -> RobotState:
        """The robot's own sensors at the latest snapshot (see module docstring)."""
        sd = self.data.sensordata
        ix = self.index
        pelvis_quat = sd[ix.pelvis_imu_quat].copy()
        return RobotState(
            time_s=self._snapshot_time_s,
            q_rad=sd[ix.joint_pos_sensor].copy(),
            dq_rad_s=sd[ix.joint_vel_sensor].copy(),
            tau_est_nm=self._force.copy(),
            pelvis_quat_wxyz=pelvis_quat,
            pelvis_gyro_rad_s=sd[ix.pelvis_imu_gyro].copy(),
            pelvis_acc_m_s2=sd[ix.pelvis_imu_acc].copy(),
            pelvis_rpy_rad=rpy_scalar(pelvis_quat),
            torso_quat_wxyz=sd[ix.torso_imu_quat].copy(),
            torso_gyro_rad_s=sd[ix.torso_imu_gyro].copy(),
            torso_acc_m_s2=sd[ix.torso_imu_acc].copy(),
        )

    def _body_velocity(self, body_id: int) -> tuple[np.ndarray, np.ndarray]:
        """(linear, angular) velocity of the body frame origin, world axes (XBODY: frame, not CoM)."""
        vel = np.empty(6)
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_XBODY, body_id, vel, 0)
        return vel[3:].copy(), vel[:3].copy()

    def truth(self) -> GroundTruth:
        """Ground truth at the latest snapshot (same instant as robot_state())."""
        d, ix = self.data, self.index
        sd = d.sensordata
        pelvis_v, pelvis_w = self._body_velocity(ix.pelvis_body)
        base_v, base_w = self._body_velocity(ix.chair_base_body)
        seat_v, seat_w = self._body_velocity(ix.chair_seat_body)

        seat_rot = d.xmat[ix.chair_seat_body].reshape(3, 3)
        offset = d.xpos[ix.pelvis_body] - d.xpos[ix.chair_seat_body]
        in_seat = seat_rot.T @ offset

        touch = float(sd[ix.seat_touch][0])
        robot_seat = sd[ix.robot_seat_contact]
        pelvis_seat = sd[ix.pelvis_seat_contact]
        # Contact sensors report the force the first object exerts on the second: negate for the
        # force on the robot.
        feet = np.stack([-sd[s][1:4] for s in ix.foot_contacts])
        foot_counts = np.array([sd[s][0] for s in ix.foot_contacts])
        return GroundTruth(
            time_s=self._snapshot_time_s,
            pelvis_pos_m=d.xpos[ix.pelvis_body].copy(),
            pelvis_quat_wxyz=d.xquat[ix.pelvis_body].copy(),
            pelvis_lin_vel_m_s=pelvis_v,
            pelvis_ang_vel_rad_s=pelvis_w,
            torso_quat_wxyz=d.xquat[ix.torso_body].copy(),
            chair_base_pos_m=d.xpos[ix.chair_base_body].copy(),
            chair_base_quat_wxyz=d.xquat[ix.chair_base_body].copy(),
            chair_base_lin_vel_m_s=base_v,
            chair_base_ang_vel_rad_s=base_w,
            seat_pos_m=d.xpos[ix.chair_seat_body].copy(),
            seat_quat_wxyz=d.xquat[ix.chair_seat_body].copy(),
            seat_lin_vel_m_s=seat_v,
            seat_ang_vel_rad_s=seat_w,
            seat_hinge_rad=float(sd[ix.seat_hinge_sensor][0]),
            seat_contact=touch > SEAT_TOUCH_THRESHOLD_N,
            seat_touch_force_n=touch,
            seat_force_on_robot_n=-robot_seat[1:4].copy(),
            pelvis_seat_contact=bool(
                pelvis_seat[0] > 0 and np.linalg.norm(pelvis_seat[1:4]) > CONTACT_FORCE_THRESHOLD_N
            ),
            pelvis_seat_force_n=-pelvis_seat[1:4].copy(),
            foot_contact=(foot_counts > 0) & (feet[:, 2] > CONTACT_FORCE_THRESHOLD_N),
            foot_normal_force_n=feet[:, 2].copy(),
            foot_tangential_force_n=np.hypot(feet[:, 0], feet[:, 1]),
            caster_contact=np.array([sd[s][0] > 0 for s in ix.caster_contacts]),
            pelvis_in_seat_xy_m=in_seat[:2].copy(),
            torso_tilt_rad=tilt_of_matrix_scalar(d.xmat[ix.torso_body]),
            pelvis_tilt_rad=tilt_of_matrix_scalar(d.xmat[ix.pelvis_body]),
            chair_tilt_rad=tilt_of_matrix_scalar(d.xmat[ix.chair_base_body]),
        )
