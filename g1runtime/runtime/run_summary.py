"""What a run reports when it ends (`g1run --summary PATH.json`): counts, timings, faults, stops."""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from g1runtime.policy.spec import PolicySpec
from g1runtime.runtime.cycle import Stats
from g1runtime.runtime.intake import StateIntake
from g1runtime.runtime.loop_types import Fault, LoopConfig
from g1runtime.runtime.pacing import Pacer
from g1runtime.runtime.physics_rate import PhysicsRate
from g1runtime.runtime.state_machine import StateMachine


class Ran(Protocol):
    """What the summary reads of a loop (`ControlLoop`)."""

    spec: PolicySpec
    sm: StateMachine
    config: LoopConfig
    intake: StateIntake
    ticks: int
    sends: int
    compute: Stats
    inference: Stats
    latency: Stats
    clamp_counts: dict[str, int]
    max_abs_action: float

    @property
    def physics_rate(self) -> PhysicsRate | None: ...

    @property
    def faults(self) -> list[Fault]: ...

    @property
    def stops(self) -> list[dict]: ...


def run_summary(loop: Ran, *, pacer: Pacer, commands_clamped_ticks: int, max_tilt_rad: float, hot_path: str) -> dict:
    """The summary of `loop`'s run so far."""
    period, intake = pacer.period_err.summary_us(), loop.intake
    return {
        "policy": loop.spec.name,
        "ticks": loop.ticks,
        "sends": loop.sends,
        "duration_s": round(pacer.duration_s, 3),
        "final_state": loop.sm.state.value,
        "transitions": [tr.as_dict() for tr in loop.sm.transitions],
        "faults": [f.as_dict() for f in loop.faults],
        "loop": {
            "period_err_p50_us": period["p50"],
            "period_err_p99_us": period["p99"],
            "period_err_max_us": period["max"],
            "missed_deadlines": pacer.missed_deadlines,
            "lockstep": loop.config.lockstep,
            "hot_path": hot_path,
            "rehearsals": pacer.rehearsals,
        },
        "tick_compute_us": loop.compute.summary_us(),
        "inference_us": loop.inference.summary_us(("p50", "p99")),
        "state_to_command_us": loop.latency.summary_us(),
        "crc_rejected": intake.crc_rejected,
        "decode_errors": intake.decode_errors,
        "repeated_states": intake.repeated,
        "implausible_states": intake.implausible,
        "clamped_joint_ticks": dict(loop.clamp_counts),
        "commands_clamped_ticks": commands_clamped_ticks,
        "max_abs_action": round(loop.max_abs_action, 4),
        "max_tilt_deg": round(float(np.degrees(max_tilt_rad)), 2),
        "stops": [dict(stop) for stop in loop.stops],
    } | _physics(loop.physics_rate)


def _physics(rate: PhysicsRate | None) -> dict:
    """A simulator peer's physics rate against the wall (absent on the robot; None: too little motion)."""
    if rate is None:
        return {}
    value = rate.rate
    return {"physics_rate": None if math.isnan(value) else round(value, 3)}
