"""The mirror's side of the wire: simulator state → robot messages, LowCmd_ → motor command.

`StateWriter` keeps one C-image record per message and, for the 500 Hz LowState_ and torso
IMU, copies straight from MjData's sensor and ctrl arrays into the record's numpy views (the
same numbers `SeatedG1Sim.robot_state()` reports, without building a RobotState per sample),
then encodes with `firmware_msgs.codec` (CRC + one gather). Fields that change slowly —
motor temperatures, bus voltage, motor mode — are written by `set_slow_fields` at the battery
rate and stay in the record in between.

Only one thread may use a StateWriter: a field written while another thread encodes would
give a sample whose CRC does not match its bytes.

LowState_ fields the mirror fills (everything else stays 0, as on a robot without errors):
`mode_pr` 0 (PR), `mode_machine`, `tick`, `imu_state` (pelvis IMU: quaternion w,x,y,z, body
gyro, specific force, ZYX rpy, temperature), per motor `mode`, `q`, `dq`, `tau_est` (the
driver's torque), `temperature[0]` winding / `[1]` case, `vol` (bus = pack voltage),
`wireless_remote`, `crc`.
"""

from __future__ import annotations

import math

import numpy as np

from firmware_msgs.bms import BatteryLike, bms_fields_from
from firmware_msgs.codec import BMSSTATE, IMUSTATE, LOWSTATE, TRUTH, Record
from firmware_msgs.g1_joints import NUM_JOINTS
from g1runtime.geometry.rotations import rpy_into, yaw_scalar
from g1runtime.mirror.peer_profile import ROBOT_QUIRKS, PeerQuirks
from g1runtime.sim.motors import MotorCommand
from g1runtime.sim.physics import GroundTruth, SeatedG1Sim

IMU_TEMPERATURE_C = 35
"""Reported IMU temperature (the robot's IMUs run warm; nothing reads it)."""


def motor_command_of(rec: Record) -> MotorCommand:
    """The 29-motor command carried by a decoded LowCmd_ record (slots 29..34 ignored)."""
    m = rec["motor_cmd"]
    n = NUM_JOINTS
    return MotorCommand(
        q_rad=m["q"][:n].astype(np.float64),
        dq_rad_s=m["dq"][:n].astype(np.float64),
        tau_nm=m["tau"][:n].astype(np.float64),
        kp=m["kp"][:n].astype(np.float64),
        kd=m["kd"][:n].astype(np.float64),
        mode=m["mode"][:n].astype(np.int64),
    )


def motor_block_bytes(rec: Record) -> bytes:
    """The C-image bytes of motor_cmd[0..28] (to recognise a re-sent identical command cheaply)."""
    start = 4  # mode_pr, mode_machine, 2 padding bytes
    return rec.image[start : start + 28 * NUM_JOINTS].tobytes()


def heading_twist(quat_wxyz: np.ndarray, lin_vel_world: np.ndarray, ang_vel_world: np.ndarray) -> np.ndarray:
    """(3,) [vx, vy, wz]: horizontal velocity in the yaw-only frame of `quat_wxyz`, and yaw rate."""
    yaw = yaw_scalar(quat_wxyz)
    c, s = math.cos(yaw), math.sin(yaw)
    vx, vy = float(lin_vel_world[0]), float(lin_vel_world[1])
    return np.array([c * vx + s * vy, -s * vx + c * vy, float(ang_vel_world[2])])


class StateWriter:
    """Reused records + views for one `SeatedG1Sim`; encodes the robot's messages."""

    def __init__(self, sim: SeatedG1Sim, *, mode_machine: int, quirks: PeerQuirks = ROBOT_QUIRKS):
        """`quirks`: a peer that leaves LowState_.tick and .crc at 0 (g1runtime.mirror.peer_profile)."""
        self._quirks = quirks
        if not 0 <= mode_machine <= 255:
            raise ValueError(f"mode_machine={mode_machine}; expected 0..255 (uint8; 5 on a 29-DoF G1)")
        self.sim = sim
        sd, ix = sim.data.sensordata, sim.index
        n = NUM_JOINTS
        # Sources: views into MjData (stable for the MjData's lifetime).
        self._src = (
            (sd[ix.joint_pos_sensor], "q"),
            (sd[ix.joint_vel_sensor], "dq"),
            (sim.data.actuator_force[ix.actuators], "tau_est"),
        )
        self._pelvis = (sd[ix.pelvis_imu_quat], sd[ix.pelvis_imu_gyro], sd[ix.pelvis_imu_acc])
        self._torso = (sd[ix.torso_imu_quat], sd[ix.torso_imu_gyro], sd[ix.torso_imu_acc])

        self.lowstate = LOWSTATE.new()
        ls = self.lowstate
        ls["mode_pr"] = 0
        ls["mode_machine"] = mode_machine
        motors = ls["motor_state"]
        self._dst_motor = [(src, motors[name][:n]) for src, name in self._src]
        self._dst_mode = motors["mode"][:n]
        self._dst_temp = motors["temperature"][:n]
        self._dst_vol = motors["vol"][:n]
        self._tick = ls.fields  # np.void: item assignment writes the image
        self._dst_remote = ls["wireless_remote"]
        self._remote_src: bytes | None = None
        self._pelvis_dst = self._imu_views(ls["imu_state"])
        ls["imu_state"]["temperature"] = IMU_TEMPERATURE_C

        self.torso_imu = IMUSTATE.new()
        self._torso_dst = self._imu_views(self.torso_imu.fields)
        self.torso_imu["temperature"] = IMU_TEMPERATURE_C

        self.truth = TRUTH.new()
        self.bms = BMSSTATE.new()

    @staticmethod
    def _imu_views(imu: np.void) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return imu["quaternion"], imu["gyroscope"], imu["accelerometer"], imu["rpy"]

    @property
    def mode_machine(self) -> int:
        return int(self.lowstate["mode_machine"])

    # -- slow fields ---------------------------------------------------------------------------
    def set_slow_fields(
        self, *, motor_mode: np.ndarray, winding_c: np.ndarray, case_c: np.ndarray, bus_voltage_v: float
    ) -> None:
        """Motor mode (29,), temperatures (29,) °C and bus voltage, until the next call."""
        self._dst_mode[:] = motor_mode
        self._dst_temp[:, 0] = np.clip(np.rint(winding_c), -32768, 32767)
        self._dst_temp[:, 1] = np.clip(np.rint(case_c), -32768, 32767)
        self._dst_vol[:] = bus_voltage_v

    # -- hot path ------------------------------------------------------------------------------
    @staticmethod
    def _fill_imu(
        dst: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], src: tuple[np.ndarray, np.ndarray, np.ndarray]
    ) -> None:
        quat, gyro, acc = src
        d_quat, d_gyro, d_acc, d_rpy = dst
        d_quat[:] = quat
        d_gyro[:] = gyro
        d_acc[:] = acc
        rpy_into(quat, d_rpy)

    def lowstate_bytes(self, tick: int, remote: bytes) -> bytes:
        """Framed LowState_ of the simulator's latest snapshot, with `tick` (ms) and the remote bytes."""
        for src, dst in self._dst_motor:
            dst[:] = src
        self._fill_imu(self._pelvis_dst, self._pelvis)
        self._tick["tick"] = 0 if self._quirks.frozen_tick else tick & 0xFFFFFFFF
        if remote is not self._remote_src:
            self._dst_remote[:] = np.frombuffer(remote, dtype=np.uint8)
            self._remote_src = remote
        data = LOWSTATE.encode(self.lowstate)
        return data[:-4] + bytes(4) if self._quirks.zero_crc else data  # crc: the body's last field

    def torso_imu_bytes(self) -> bytes:
        """Framed IMUState_ of the torso IMU (`rt/secondary_imu`), same snapshot as the LowState_."""
        self._fill_imu(self._torso_dst, self._torso)
        return IMUSTATE.encode(self.torso_imu)

    # -- low rate --------------------------------------------------------------------------------
    def truth_bytes(self, truth: GroundTruth, *, battery_power_w: float, positive_work_j: float) -> bytes:
        """Framed g1sim Truth_ of a GroundTruth, plus what the mirror integrates itself."""
        r = self.truth
        r["time_s"] = truth.time_s
        r["pelvis_pos_m"] = truth.pelvis_pos_m
        r["pelvis_quat_wxyz"] = truth.pelvis_quat_wxyz
        r["pelvis_lin_vel_m_s"] = truth.pelvis_lin_vel_m_s
        r["pelvis_ang_vel_rad_s"] = truth.pelvis_ang_vel_rad_s
        r["pelvis_twist_heading"] = heading_twist(
            truth.pelvis_quat_wxyz, truth.pelvis_lin_vel_m_s, truth.pelvis_ang_vel_rad_s
        )
        r["chair_pos_m"] = truth.chair_base_pos_m
        r["chair_quat_wxyz"] = truth.chair_base_quat_wxyz
        r["chair_lin_vel_m_s"] = truth.chair_base_lin_vel_m_s
        r["seat_hinge_rad"] = truth.seat_hinge_rad
        r["seat_contact"] = int(truth.seat_contact)
        r["pelvis_seat_contact"] = int(truth.pelvis_seat_contact)
        r["seat_force_n"] = truth.seat_force_on_robot_n
        r["pelvis_in_seat_xy_m"] = truth.pelvis_in_seat_xy_m
        r["foot_contact"] = truth.foot_contact.astype(np.uint8)
        r["foot_normal_force_n"] = truth.foot_normal_force_n
        r["foot_tangential_force_n"] = truth.foot_tangential_force_n
        r["caster_contact"] = truth.caster_contact.astype(np.uint8)
        r["torso_tilt_rad"] = truth.torso_tilt_rad
        r["pelvis_tilt_rad"] = truth.pelvis_tilt_rad
        r["chair_tilt_rad"] = truth.chair_tilt_rad
        r["battery_power_w"] = battery_power_w
        r["positive_work_j"] = positive_work_j
        return TRUTH.encode(r)

    def bms_bytes(self, reading: BatteryLike, *, cycle: int = 0) -> bytes:
        """Framed BmsState_ of a battery reading (convention: firmware_msgs.bms)."""
        for name, value in bms_fields_from(reading, cycle=cycle).items():
            self.bms[name] = value
        return BMSSTATE.encode(self.bms)
