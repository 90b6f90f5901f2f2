"""One evaluation rollout: the real control loop against the mirror, in lockstep, in one process.

Nothing is re-implemented for evaluation: the policy is loaded and validated by `load_policy`, the
command goes through `ControlLoop` (observations, safety, state machine, LowCmd_ bytes with CRC)
over an `InprocBus` to the `Mirror`, which steps MuJoCo one control period per command and answers
with LowState_ bytes and its ground truth. The evaluator only listens: a loop hook samples the
mirror's `sim/truth` each tick while the policy drives, and asks the loop to stop when a training
termination (tilt > 70°, seat contact lost ≥ 1 s) happens. When the schedule is over the hook ends
the rollout the way its spec says (`STOP_PATHS`): a cut (the scored window is over) or an operator
stop from motion (the loop's settle), and then records how the robot came to rest.

`run_rollout(spec)` is a pure function of a picklable `RolloutSpec`, so it can be mapped over a
process pool here or over a cluster (e.g. `ray.remote(run_rollout)`) for larger sweeps.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from firmware_msgs.codec import TRUTH
from g1runtime.eval.conditions import build_sim
from g1runtime.eval.metrics import SEAT_LOSS_TERMINATION_S, TILT_TERMINATION_RAD, Series
from g1runtime.policy import LoadedPolicy, load_policy
from g1runtime.runtime.commands import CommandSchedule
from g1runtime.runtime.loop import ControlLoop, LoopConfig, TickRecord
from g1runtime.runtime.safety import SafetyConfig
from g1runtime.runtime.settle import SettleConfig
from g1runtime.runtime.state_machine import Event, State, StateMachineConfig
from g1runtime.transport import InprocBus, Role, Topic

# Eval preamble: ramp (trivial: the mirror starts in the seated default), a short hold, then the policy.
_EVAL_STATE_MACHINE = StateMachineConfig(ramp_s=0.5, blend_s=0.1, stop_hold_s=0.1, damping_exit_s=0.0)
_STOP_STATE_MACHINE = StateMachineConfig(ramp_s=0.5)
"""Stops are scored on the runtime's own blend, hold and damping times (only the trivial ramp is short)."""
_EVAL_HOLD_S = 0.1
AFTER_EXIT_S = 3.0
"""After a stop's run ended, the robot is watched this long under the last command it got (damping:
the G1's drivers hold the last command), so a chair still rolling when the run ends shows."""

STOP_PATHS = {
    "cut": "damping at once (scoring protocols: nothing after the schedule is scored)",
    "exit": "the run's orderly end: duration reached, Ctrl-C/SIGTERM, a stop on the command channel",
    "disengage": "remote B: settle, hold, then the run ends from the hold",
}
"""How a rollout ends after its schedule."""


@dataclass(frozen=True, kw_only=True)
class RolloutSpec:
    """What to run: a policy, a command schedule, a seed."""

    policy: str
    spec: str | None = None
    segments: tuple[tuple[float, tuple[float, float, float]], ...]
    """(duration_s, (vx, vy, wz)) pieces of the command schedule, from the moment the policy drives."""
    seed: int = 0
    randomize_chair: bool = False
    """Draw the chair's parameters from the paper's domain-randomization ranges (Table III)."""
    conditions: str = "nominal"
    """"nominal" or "paper" (Table III scene, pushes, actor noise; g1runtime.eval.conditions)."""
    joint_friction_nm: float = 0.0
    """Coulomb friction on every robot joint (`SceneConfig.joint_friction_nm`; with "paper", it
    replaces the DR draw)."""
    label: str = ""
    stop: str = "cut"
    """How the rollout ends after its schedule: one of STOP_PATHS."""
    settle: SettleConfig | None = None
    """The loop's settle for an operator stop (None: the runtime's default)."""

    def __post_init__(self) -> None:
        if self.stop not in STOP_PATHS:
            raise ValueError(f"RolloutSpec.stop={self.stop!r}: expected one of {', '.join(STOP_PATHS)}")

    @property
    def duration_s(self) -> float:
        return float(sum(d for d, _ in self.segments))


@dataclass(frozen=True, kw_only=True)
class RolloutResult:
    spec: RolloutSpec
    series: Series
    terminated: str | None
    """Training termination that ended the rollout early, or None (timeout success)."""
    policy_start_s: float
    faults: tuple[str, ...]
    robot_mass_kg: float
    wall_s: float
    sim_s: float
    dt_s: float = 0.02
    extra: dict = field(default_factory=dict)

    @property
    def success(self) -> bool:
        return self.terminated is None and not self.faults


class _Recorder:
    """Loop hook: samples truth while the policy drives; stops the loop on a termination."""

    _FIELDS = (
        "t",
        "requested",
        "command",
        "measured",
        "pelvis_xy",
        "seat_xy",
        "torso_tilt",
        "chair_tilt",
        "seat_contact",
        "foot_contact",
        "foot_normal_n",
        "foot_tangential_n",
        "positive_work_j",
        "joint_speed_max",
    )

    def __init__(
        self, monitor, loop: ControlLoop, schedule: CommandSchedule, dt_s: float, *, duration_s: float, stop: str
    ):
        self._monitor, self._loop, self._schedule = monitor, loop, schedule
        self.rows: dict[str, list] = {k: [] for k in self._FIELDS}
        self.terminated: str | None = None
        self._lost = 0
        self._lost_limit = int(np.ceil(SEAT_LOSS_TERMINATION_S / dt_s - 1e-9))
        self._duration_s, self._stop = duration_s, stop
        self._stopped_at: float | None = None
        self.stop: dict = {}
        """After the schedule: how the robot came to rest (max tilts, speed at the stop, distance rolled)."""

    def __call__(self, record: TickRecord) -> None:
        start = self._loop.sm.policy_since()
        if start is None or self.terminated:
            return
        if self._stopped_at is None and record.t - start >= self._duration_s - 1e-9:
            self._request_stop(record.t)
        sample = self._monitor.latest(Topic.SIM_TRUTH)
        if sample is None:
            return
        truth = TRUTH.decode(sample.data)
        if self._stopped_at is not None:
            self.after_stop(truth, record.state)
            return
        if record.state != State.POLICY.value:
            return
        r = self.rows
        r["t"].append(round(record.t - start, 9))  # lockstep ticks: exact grid
        r["requested"].append(self._schedule.command(record.t, None).copy())
        r["command"].append(record.command.copy())
        r["measured"].append(truth["pelvis_twist_heading"].astype(np.float64))
        r["pelvis_xy"].append(truth["pelvis_pos_m"][:2].astype(np.float64))
        r["seat_xy"].append(truth["pelvis_in_seat_xy_m"].astype(np.float64))
        r["torso_tilt"].append(float(truth["torso_tilt_rad"]))
        r["chair_tilt"].append(float(truth["chair_tilt_rad"]))
        r["seat_contact"].append(bool(truth["seat_contact"]))
        r["foot_contact"].append(truth["foot_contact"].astype(bool))
        r["foot_normal_n"].append(truth["foot_normal_force_n"].astype(np.float64))
        r["foot_tangential_n"].append(truth["foot_tangential_force_n"].astype(np.float64))
        r["positive_work_j"].append(float(truth["positive_work_j"]))
        r["joint_speed_max"].append(float(np.max(np.abs(record.dq))))
        self._lost = 0 if truth["seat_contact"] else self._lost + 1
        if truth["torso_tilt_rad"] > TILT_TERMINATION_RAD:
            self.terminated = "torso_tilt"
        elif truth["chair_tilt_rad"] > TILT_TERMINATION_RAD:
            self.terminated = "chair_tilt"
        elif self._lost >= self._lost_limit:
            self.terminated = "seat_contact_lost"
        if self.terminated:
            self._loop.events.put((Event.ESTOP, f"eval termination: {self.terminated}"))
            self._loop.events.put((Event.EXIT, "eval termination"))

    def _request_stop(self, t: float) -> None:
        self._stopped_at = t
        events = self._loop.events
        if self._stop == "cut":
            events.put((Event.ESTOP, "eval: schedule done"))
            events.put((Event.EXIT, "eval: schedule done"))
        elif self._stop == "exit":
            events.put((Event.EXIT, "eval: orderly stop"))
        else:
            events.put((Event.DISENGAGE, "eval: remote B"))

    def after_stop(self, truth, state: str | None) -> None:
        """From the stop request to the end (`state` None: after the run): the worst tilts, and how far
        and how fast the chair went."""
        stop = self.stop
        xy = truth["pelvis_pos_m"][:2].astype(np.float64)
        if not stop:  # the twist over the last 0.5 s driven: a push-and-glide gait's rate swings within a stride
            recent = np.mean(self.rows["measured"][-25:], axis=0) if self.rows["measured"] else np.zeros(3)
            stop.update(
                speed_at_stop_mps=float(np.linalg.norm(recent[:2])),
                yaw_rate_at_stop_radps=float(recent[2]),
                xy0=xy,
                max_pelvis_tilt_rad=0.0,
                max_torso_tilt_rad=0.0,
            )
        stop["max_pelvis_tilt_rad"] = max(stop["max_pelvis_tilt_rad"], float(truth["pelvis_tilt_rad"]))
        stop["max_torso_tilt_rad"] = max(stop["max_torso_tilt_rad"], float(truth["torso_tilt_rad"]))
        stop["rolled_m"] = float(np.linalg.norm(xy - stop["xy0"]))
        if self._stop == "disengage" and state == State.HOLD.value and not self._loop.sm.exit_requested:
            self._loop.events.put((Event.EXIT, "eval: end from the hold"))

    def stop_report(self) -> dict:
        """`stop` without its working state, in degrees and metres, with the loop's account of the stop."""
        s = self.stop
        if not s:
            return {}
        loop_stops = self._loop.stops
        return {
            "speed_at_stop_mps": round(s["speed_at_stop_mps"], 4),
            "yaw_rate_at_stop_radps": round(s["yaw_rate_at_stop_radps"], 4),
            "max_pelvis_tilt_deg": round(float(np.degrees(s["max_pelvis_tilt_rad"])), 2),
            "max_torso_tilt_deg": round(float(np.degrees(s["max_torso_tilt_rad"])), 2),
            "rolled_m": round(s["rolled_m"], 4),
            "loop": loop_stops[-1] if loop_stops else None,
        }

    def series(self) -> Series:
        empty = {
            "requested": (0, 3),
            "command": (0, 3),
            "measured": (0, 3),
            "pelvis_xy": (0, 2),
            "seat_xy": (0, 2),
            "foot_contact": (0, 2),
            "foot_normal_n": (0, 2),
            "foot_tangential_n": (0, 2),
        }
        return Series(**{k: np.array(v) if v else np.zeros(empty.get(k, (0,))) for k, v in self.rows.items()})


def _or_nan(value: float | None) -> float:
    return float("nan") if value is None else value


def _watch_after_exit(loop: ControlLoop, monitor, recorder: _Recorder, ticks: int) -> None:
    """Lockstep: the mirror steps one control period per command; re-send the loop's last one (damping)."""
    wire = loop.transport
    for _ in range(ticks):
        latest = wire.latest(Topic.LOWSTATE)
        loop.resend()
        if latest is None or wire.wait_newer(Topic.LOWSTATE, latest.seq, loop.config.lockstep_timeout_s) is None:
            return
        sample = monitor.latest(Topic.SIM_TRUTH)
        if sample is not None:
            recorder.after_stop(TRUTH.decode(sample.data), None)


@lru_cache(maxsize=4)
def _policy(path: str, spec: str | None) -> LoadedPolicy:
    return load_policy(path, spec)


@lru_cache(maxsize=2)
def _scene(randomized_seed: int | None, joint_friction_nm: float = 0.0):
    """(MjModel, SceneIndex): one compiled scene per worker process (and per randomized chair).

    Only the compiled model is cached, never a simulator: MjData, the motor drivers and their
    counters are per rollout, so no rollout starts from what the previous one left behind.
    """
    from g1runtime.sim.chair import ChairConfig, with_randomization
    from g1runtime.sim.model import SceneConfig, SceneIndex, build_model, with_chair

    cfg = SceneConfig(joint_friction_nm=joint_friction_nm)
    if randomized_seed is not None:
        cfg = with_chair(cfg, with_randomization(ChairConfig(), np.random.default_rng(randomized_seed)))
    model = build_model(cfg)
    return model, SceneIndex.from_model(model)


def _sim(spec: RolloutSpec):
    """A fresh simulator (its own MjData and drivers) per rollout: on the cached compiled scene, or
    under the paper's conditions on a scene drawn from the rollout's seed (g1runtime.eval.conditions)."""
    from g1runtime.sim.physics import SeatedG1Sim

    if spec.conditions != "nominal":
        return build_sim(
            spec.conditions,
            seed=spec.seed,
            randomize_chair=spec.randomize_chair,
            joint_friction_nm=spec.joint_friction_nm,
        )
    model, index = _scene(spec.seed if spec.randomize_chair else None, spec.joint_friction_nm)
    return SeatedG1Sim(model, index)


def robot_mass_kg(sim) -> float:
    """Mass of the robot's kinematic tree (everything under the pelvis's root)."""
    model, root = sim.model, sim.model.body_rootid[sim.index.pelvis_body]
    return float(sum(model.body_mass[b] for b in range(model.nbody) if model.body_rootid[b] == root))


def run_rollout(spec: RolloutSpec) -> RolloutResult:
    """Run one rollout (see the module docstring)."""
    from g1runtime.mirror.node import Mirror, MirrorConfig

    t_wall = time.perf_counter()
    policy = _policy(spec.policy, spec.spec)
    sim = _sim(spec)
    bus = InprocBus()
    controller = bus.endpoint(Role.CONTROLLER)
    monitor = bus.endpoint(Role.MONITOR)
    mirror = Mirror(sim, bus.endpoint(Role.ROBOT), MirrorConfig(lockstep=True, seed=spec.seed, headless=True))
    config = LoopConfig(
        lockstep=True,
        autostart=True,
        autostart_hold_s=_EVAL_HOLD_S,
        state_machine=_EVAL_STATE_MACHINE if spec.stop == "cut" else _STOP_STATE_MACHINE,
        safety=SafetyConfig(max_tilt_rad=TILT_TERMINATION_RAD),
        first_state_timeout_s=2.0,
        settle=spec.settle if spec.settle is not None else SettleConfig(),
    )
    loop = ControlLoop(transport=controller, policy=policy, commands=None, config=config)  # type: ignore[arg-type]
    schedule = CommandSchedule(spec.segments, loop.sm)
    loop.commands = schedule
    recorder = _Recorder(
        monitor, loop, schedule, policy.spec.control_period_s, duration_s=spec.duration_s, stop=spec.stop
    )
    loop.hooks = (recorder,)
    try:
        mirror.start()
        loop.run()
        if spec.stop != "cut" and recorder.terminated is None:
            _watch_after_exit(loop, monitor, recorder, round(AFTER_EXIT_S / policy.spec.control_period_s))
    finally:
        mirror.close()
        for ep in (controller, monitor):
            ep.close()
    series = recorder.series().window(0.0, spec.duration_s)
    return RolloutResult(
        spec=spec,
        series=series,
        terminated=recorder.terminated,
        policy_start_s=_or_nan(loop.sm.policy_since()),
        faults=tuple(f.kind for f in loop.faults),
        robot_mass_kg=robot_mass_kg(sim),
        wall_s=time.perf_counter() - t_wall,
        sim_s=loop.duration_s,
        dt_s=policy.spec.control_period_s,
        extra={"stop": recorder.stop_report()} if spec.stop != "cut" else {},
    )
