"""How fast a simulator's physics runs against the wall clock, from the joint states alone.

A simulator peer (unitree_mujoco) has no clock in its LowState_: `tick` stays 0. When its machine is
loaded, its physics falls behind real time while its publisher keeps sending on time, and the
policy, still ticking at 50 Hz, drives a slowed world (measured beside this project's trainer on 2
cores: 0.25-0.35x, and both policies fell). Between two states, each joint moved by Δq while its
velocity averaged q̇ (trapezoid), so the simulated time that passed is Δq·q̇ / |q̇|² (least squares
over the joints); summed over the run and divided by the wall time between the states' arrivals, it
is the physics' rate. Only intervals in which the joints move (|q̇|² ≥ `min_speed_sq`) count: a still
robot says nothing about time.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from firmware_msgs import g1_joints as gj
from g1runtime.runtime.robot_profile import Freshness, RobotProfile

log = logging.getLogger(__name__)

SLOW_PHYSICS = 0.8
"""Below this rate a run against a simulator is not representative of the policy (logged)."""

WINDOW_TICKS = 250
"""The rate is judged every this many control ticks (5 s at 50 Hz) while the run goes on."""


class PhysicsRate:
    """Accumulates simulated time against wall time over consecutive fresh states (`add`)."""

    def __init__(self, n_joints: int, *, min_speed_sq: float = 0.05, min_wall_s: float = 1.0) -> None:
        self.min_speed_sq = min_speed_sq
        self.min_wall_s = min_wall_s
        self._q, self._dq = np.zeros(n_joints), np.zeros(n_joints)
        self._mean_dq, self._step = np.zeros(n_joints), np.zeros(n_joints)
        self._t_ns: int | None = None
        self.sim_s = 0.0
        """Simulated time over the counted intervals."""
        self.wall_s = 0.0
        """Wall time over the same intervals."""
        self._window = (0.0, 0.0)
        """(sim_s, wall_s) when `take_window` was last called."""

    def add(self, q: np.ndarray, dq: np.ndarray, t_recv_ns: int) -> None:
        """A fresh state: joint positions and velocities (copied) and its arrival time."""
        if self._t_ns is not None and t_recv_ns > self._t_ns:
            np.add(dq, self._dq, out=self._mean_dq)
            self._mean_dq *= 0.5
            speed_sq = float(np.dot(self._mean_dq, self._mean_dq))
            if speed_sq >= self.min_speed_sq:
                np.subtract(q, self._q, out=self._step)
                self.sim_s += float(np.dot(self._step, self._mean_dq)) / speed_sq
                self.wall_s += (t_recv_ns - self._t_ns) * 1e-9
        np.copyto(self._q, q)
        np.copyto(self._dq, dq)
        self._t_ns = t_recv_ns

    def take_window(self) -> float:
        """The rate since the previous call (nan: under `min_wall_s` of moving intervals; the window then
        goes on), for a warning while the run goes on."""
        sim, wall = self.sim_s - self._window[0], self.wall_s - self._window[1]
        if wall < self.min_wall_s:
            return math.nan
        self._window = (self.sim_s, self.wall_s)
        return sim / wall

    @property
    def rate(self) -> float:
        """Simulated seconds per wall second (nan until `min_wall_s` of moving intervals were seen)."""
        return self.sim_s / self.wall_s if self.wall_s >= self.min_wall_s else math.nan


class PhysicsWatch(PhysicsRate):
    """The loop's physics rate: every fresh state in (`tick`), and a warning once per run when a
    window of `WINDOW_TICKS` control ticks ran below `SLOW_PHYSICS`."""

    def __init__(self, n_joints: int) -> None:
        super().__init__(n_joints)
        self._warned = False

    def tick(self, fresh_state, ticks: int) -> None:
        """One control tick: `fresh_state` (q, dq, t_recv_ns) if the tick took a new state, else None."""
        if fresh_state is not None:
            self.add(fresh_state.q, fresh_state.dq, fresh_state.t_recv_ns)
        if ticks % WINDOW_TICKS == 0:
            self.warn_if_slow(self.take_window())

    def warn_if_slow(self, rate: float) -> None:
        if rate < SLOW_PHYSICS and not self._warned:
            self._warned = True
            log.warning(
                "the simulator's physics runs at %.2f× real time (from the joints' motion, last ~5 s): the policy "
                "drives a slowed world and may fall; free the machine's cores (the summary has the run's rate)",
                rate,
            )


def physics_watch(profile: RobotProfile) -> PhysicsWatch | None:
    """A watch for a peer without a clock (freshness judged by content: a simulator), else None."""
    return PhysicsWatch(gj.NUM_JOINTS) if profile.freshness is Freshness.CONTENT else None
