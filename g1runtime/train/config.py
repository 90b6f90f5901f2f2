"""Settings of the seated-locomotion training: environment, commands, rewards, noise, DR and PPO.

Defaults are the paper's (Sec. III, Tables II and III) where it gives a number, and ours where it
does not (reward weights, kernel widths, the command mix); each field says which. Four choices
differ from the paper on purpose, for the CPU budget of this project (about 11.5M control steps an
hour instead of 4096 GPU environments):

* 256 environments × 24-step rollouts (paper: 4096 × 24). The rollout length is the paper's; the
  environment count is what two cores step in ~2 s, so an iteration (6144 samples, 4 minibatches
  of 1536) stays a sane PPO batch and one checkpoint interval is a few minutes.
* The KL-adaptive learning rate is adapted once per iteration on the whole rollout, with a floor
  of 1e-4 (rsl_rl adapts per minibatch; with small minibatches that collapsed to 1e-5 and learning
  stopped in an earlier experiment here).
* Entropy coefficient 0.004 (paper 0.01), for the same small batches (see PpoConfig.entropy_coef).
* Linear command range ±0.6 m/s (paper ±1.0): the issue's targets are at ≤ 0.5 m/s, and a budget of
  tens of millions of steps is better spent there; `--lin-vel-max 1.0` gives the paper's range.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass, field
from pathlib import Path

from g1runtime.policy import POLICIES_DIR
from g1runtime.sim.randomization import DomainRandomizationConfig, NoiseConfig

DEFAULT_SPEC_PATH = POLICIES_DIR / "stay_seated_g1.toml"


def _check_range(name: str, lo_hi: tuple[float, float], *, lower: float = -math.inf) -> None:
    lo, hi = lo_hi
    if not (math.isfinite(lo) and math.isfinite(hi) and lower <= lo <= hi):
        raise ValueError(f"{name}={lo_hi!r}; expected finite (lo, hi) with {lower} <= lo <= hi")


@dataclass(frozen=True, kw_only=True)
class CommandConfig:
    """How velocity commands [vx, vy, wz] (pelvis heading frame) are drawn during an episode."""

    lin_vel_max_mps: float = 0.6
    """Largest |vx| and |vy| at the end of the curriculum (paper: 1.0; the issue's targets are at ≤ 0.5)."""
    yaw_rate_max_radps: float = 0.5
    """Largest |wz| (paper: 0.5)."""
    resample_interval_s: tuple[float, float] = (4.0, 10.0)
    """A new command is drawn after U(lo, hi) seconds; the evaluator holds each command 10 s."""
    zero_fraction: float = 0.1
    """Share of draws that are exactly zero (sit still)."""
    axis_fraction: float = 0.4
    """Share of draws along one axis only (±vx, ±vy or ±wz), the evaluator's fixed-command cases;
    the axis and sign are chosen in proportion to how badly each of the six is tracked, so weak
    directions (backward, turning) are drawn more often. The rest are uniform over the box."""
    axis_min_speed_fraction: float = 0.25
    """Single-axis magnitudes are U(this × current max, current max)."""
    difficulty_smoothing: float = 0.05
    """Per-iteration EMA factor of the six directions' relative tracking errors."""
    difficulty_floor: float = 0.25
    """Added to every direction's relative error before normalising, so none is starved."""
    curriculum: bool = False
    """CC: start from a fraction of the ranges and widen them linearly."""
    curriculum_start_fraction: float = 0.5
    """CC: fraction of lin_vel_max_mps at iteration 0 (the paper starts at 0.5 of 1.0 m/s)."""
    curriculum_ramp_iterations: int = 1500
    """CC: iterations to reach the full range (paper: a step at 2000 of 10,000)."""
    curriculum_yaw: bool = False
    """CC: widen the yaw range too (the paper keeps it fixed)."""

    def __post_init__(self) -> None:
        if not (0.0 < self.lin_vel_max_mps <= 2.0 and 0.0 < self.yaw_rate_max_radps <= 2.0):
            raise ValueError(
                f"CommandConfig: lin_vel_max_mps={self.lin_vel_max_mps}, yaw_rate_max_radps={self.yaw_rate_max_radps}; "
                "expected 0 < value <= 2"
            )
        _check_range("CommandConfig.resample_interval_s", self.resample_interval_s, lower=0.1)
        for name in (
            "zero_fraction",
            "axis_fraction",
            "axis_min_speed_fraction",
            "difficulty_smoothing",
            "curriculum_start_fraction",
        ):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"CommandConfig.{name}={value}; expected 0 <= value <= 1")
        if self.zero_fraction + self.axis_fraction > 1.0:
            raise ValueError(
                f"CommandConfig: zero_fraction + axis_fraction = {self.zero_fraction + self.axis_fraction}; "
                "expected <= 1"
            )
        if self.difficulty_floor < 0.0 or self.curriculum_ramp_iterations < 1:
            raise ValueError("CommandConfig: expected difficulty_floor >= 0 and curriculum_ramp_iterations >= 1")


@dataclass(frozen=True, kw_only=True)
class RewardConfig:
    """Reward weights (per second: the env multiplies each term by the 0.02 s control period, as mjlab).

    The paper names the terms but not their weights; these are ours. Tracking uses two exp kernels
    per quantity: a narrow one, so that standing still under a 0.3 m/s command earns little
    (exp(−0.3²/0.2²) = 0.11), and a wide one that still gives a gradient far from the target.
    """

    tracking_filter_time_s: float = 0.25
    """Time constant of the low-pass (EMA) twist the tracking kernels compare with the command.
    On a swivel seat, exploration noise on the legs makes the pelvis yaw jitter by ~1 rad/s RMS
    (measured here: 0.92 rad/s with σ 0.55 leg noise, 0.007 without), which swamps a 0.2 rad/s
    kernel on the instantaneous rate; the filter keeps the signal of a sustained push."""
    twist_jitter: float = -0.5
    """−|twist − filtered twist|² ([vx, vy, wz]): the evaluator scores the instantaneous twist, so
    high-frequency wobble the filter hides is paid for here."""
    track_lin_fine: float = 1.5
    """Narrow kernel on the xy velocity error (pelvis heading frame, filtered)."""
    track_lin_fine_std_mps: float = 0.2
    """σ of the narrow linear-velocity kernel."""
    track_lin_coarse: float = 0.5
    """Wide kernel on the xy velocity error."""
    track_lin_coarse_std_mps: float = 0.6
    """σ of the wide linear-velocity kernel."""
    track_yaw_fine: float = 1.0
    """Narrow kernel on the yaw-rate error."""
    track_yaw_fine_std_radps: float = 0.2
    """σ of the narrow yaw-rate kernel."""
    track_yaw_coarse: float = 0.5
    """Wide kernel on the yaw-rate error."""
    track_yaw_coarse_std_radps: float = 0.6
    """σ of the wide yaw-rate kernel."""
    torso_upright: float = 0.5
    """exp(−|g_xy|²/σ²) of the torso's projected gravity."""
    torso_upright_std: float = 0.25
    """σ on |g_xy| (≈ sin of the tilt): 0.25 ≈ 14°."""
    chair_upright: float = 0.5
    """exp(−|g_xy|²/σ²) of the chair base's projected gravity."""
    chair_upright_std: float = 0.1
    """σ on the chair's |g_xy|: 0.1 ≈ 6°."""
    posture: float = 0.5
    """exp(−mean((Δq/σ_j)²)) of the joint deviation from the seated default (σ_j per joint group)."""
    seat_pos: float = 1.0
    """Paper w_seat,pos: exp(−|pelvis_xy − nominal seat point|²/σ²)."""
    seat_pos_std_m: float = 0.05
    """Paper σ_seat."""
    seat_contact: float = 0.5
    """Paper w_seat,contact: robot on the seat top."""
    foot_clearance: float = -0.5
    """−Σ (h − h_target)² · tanh(|v_xy|/0.1) over both feet: lift the moving foot, do not drag it."""
    foot_clearance_target_m: float = 0.04
    """Swing height of a moving foot above its resting height."""
    foot_slip: float = 0.0
    """Paper w_slip (FS off: 0; FS on: 0.25): −w·I(|u_xy|+|u_ω| > ε)·Σ contact·|v_foot,xy|²."""
    foot_slip_command_threshold: float = 0.05
    """Paper ε_slip."""
    foot_impact: float = -0.002
    """−Σ (first contact) · normal force [N]: land softly."""
    torso_ang_vel: float = -0.05
    """−|ω_torso,xy|²."""
    action_rate: float = -0.02
    """−|a_t − a_{t−1}|²."""
    action_acc: float = -0.005
    """−|a_t − 2a_{t−1} + a_{t−2}|²."""
    joint_acc: float = -1e-7
    """−|q̈|² (finite difference over one control step)."""
    joint_limits: float = -2.0
    """−Σ distance beyond the soft limits (90 % of the range)."""
    zero_command_deviation: float = -0.5
    """−I(u = 0)·Σ Δq² (legs included): sit still in the default posture when told to."""
    zero_command_motion: float = 0.0
    """−I(u = 0)·Σ q̇² (all joints): no stepping when told to keep still (stage F's slow turn came from it)."""
    zero_command_still: float = 0.0
    """I(u = 0)·exp(−|filtered twist|²/σ²): no slow turn at a zero command (the tracking kernels are too wide)."""
    zero_command_still_std: float = 0.1
    """σ of that kernel, on [vx m/s, vy m/s, wz rad/s] alike."""
    termination: float = 0.0
    """Added once (not per second) on a failure termination."""

    def __post_init__(self) -> None:
        for name in (
            "track_lin_fine_std_mps",
            "track_lin_coarse_std_mps",
            "track_yaw_fine_std_radps",
            "track_yaw_coarse_std_radps",
            "torso_upright_std",
            "chair_upright_std",
            "seat_pos_std_m",
            "zero_command_still_std",
        ):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"RewardConfig.{name}={getattr(self, name)}; expected > 0")
        if not self.tracking_filter_time_s >= 0.0:
            raise ValueError(f"RewardConfig.tracking_filter_time_s={self.tracking_filter_time_s}; expected >= 0")
        penalties = (
            "twist_jitter",
            "foot_clearance",
            "foot_impact",
            "torso_ang_vel",
            "action_rate",
            "action_acc",
            "joint_acc",
            "joint_limits",
            "zero_command_deviation",
            "zero_command_motion",
            "termination",
        )
        bad = [n for n in penalties if getattr(self, n) > 0.0]
        if bad or self.foot_slip < 0.0:
            raise ValueError(f"RewardConfig: penalty weights {bad} must be <= 0 and foot_slip >= 0 (it is subtracted)")


@dataclass(frozen=True, kw_only=True)
class EnvConfig:
    """The seated-locomotion MDP."""

    episode_length_s: float = 20.0
    """Time-out (paper: 20 s); a truncation, not a failure."""
    max_tilt_rad: float = math.radians(70.0)
    """Terminate when the torso or the chair tilts more (paper: 70°)."""
    seat_loss_timeout_s: float = 1.0
    """Terminate when seat contact has been lost this long (paper: 1 s)."""
    reset_joint_noise_rad: float = 0.03
    """± uniform noise on the seated default at reset."""
    random_initial_episode_time: bool = True
    """Start the first episodes at random times, so that the time-outs of all envs do not coincide."""
    commands: CommandConfig = field(default_factory=CommandConfig)
    """Command distribution and curriculum."""
    rewards: RewardConfig = field(default_factory=RewardConfig)
    """Reward weights."""
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    """Actor observation noise."""
    domain_randomization: DomainRandomizationConfig = field(default_factory=DomainRandomizationConfig)
    """Model randomization and pushes (off unless --dr)."""
    spec_path: Path = DEFAULT_SPEC_PATH
    """The policy contract (observation terms, default posture, gains, action scale)."""
    stepping: str = "batched"
    """How the simulators step (g1runtime.train.sims): "batched" (motor law inside MuJoCo, one
    mujoco.rollout call per control step) or "reference" (Python law per physics step, the old path)."""

    def __post_init__(self) -> None:
        if self.stepping not in ("batched", "reference"):
            raise ValueError(f"EnvConfig.stepping={self.stepping!r}; expected 'batched' or 'reference'")
        if not (self.episode_length_s > 0.0 and self.seat_loss_timeout_s > 0.0):
            raise ValueError("EnvConfig: episode_length_s and seat_loss_timeout_s must be > 0")
        if not 0.0 < self.max_tilt_rad < math.pi:
            raise ValueError(f"EnvConfig.max_tilt_rad={self.max_tilt_rad}; expected 0 < value < pi")
        if not 0.0 <= self.reset_joint_noise_rad <= 0.2:
            raise ValueError(f"EnvConfig.reset_joint_noise_rad={self.reset_joint_noise_rad}; expected 0..0.2")


@dataclass(frozen=True, kw_only=True)
class PpoConfig:
    """PPO (rsl_rl) and network settings (paper Table II unless noted)."""

    actor_hidden_dims: tuple[int, ...] = (512, 256, 128)
    """Actor MLP (paper)."""
    critic_hidden_dims: tuple[int, ...] = (512, 256, 128)
    """Critic MLP (paper's size)."""
    activation: str = "elu"
    """Hidden activation (paper)."""
    init_noise_std: float = 0.5
    """Initial action std in units of the action scale (ours; mjlab's standing G1 uses 1.0)."""
    learning_rate: float = 1e-3
    """Initial Adam learning rate (paper)."""
    desired_kl: float = 0.01
    """Target KL of the adaptive schedule (rsl_rl's default)."""
    learning_rate_min: float = 1e-4
    """Floor of the adaptive schedule (rsl_rl: 1e-5, which stalled learning here)."""
    learning_rate_max: float = 1e-2
    """Ceiling of the adaptive schedule (rsl_rl's)."""
    gamma: float = 0.99
    """Discount (paper)."""
    lam: float = 0.95
    """GAE λ (paper)."""
    clip_param: float = 0.2
    """PPO clip ε (paper)."""
    entropy_coef: float = 0.004
    """Entropy bonus (paper: 0.01). With 6k-sample batches (paper: 98k) 0.01 let the action std drift up
    (0.50 → 0.58 in 400 iterations) while the chair moved only through the exploration noise;
    runs/seated_v2 switched to 0.004 at iteration 395, after which the std fell and the deterministic gait appeared."""
    value_loss_coef: float = 1.0
    """Value loss weight (rsl_rl default)."""
    num_learning_epochs: int = 5
    """Epochs over each rollout (rsl_rl default; the paper does not say)."""
    num_mini_batches: int = 4
    """Minibatches per epoch (rsl_rl default)."""
    max_grad_norm: float = 1.0
    """Gradient clipping (rsl_rl default)."""
    symmetry: bool = False
    """SY: mirrored data augmentation + mirror loss."""
    mirror_loss_coeff: float = 1.0
    """Paper λ_mir."""
    mirrored_old_log_prob: bool = False
    """SY: give each mirrored sample the old policy's log-probability of *its* action at *its*
    observation instead of rsl_rl's (the original sample's, i.e. the probability with which the
    mirrored pair was actually drawn). Off by default: while the mirror loss moves the mean at a
    mirrored observation toward the mirrored action, this ratio grows without bound for exactly those
    samples — at std 0.22 and a symmetry loss of 0.05 they start ~16 nats apart — and PPO's clip does
    not bound it for negative advantages (stage F: surrogate 3257 at iteration 719, 6.2e6 at 722,
    NaN weights at 731). At std 0.5 it read +0.02 vs −0.01 surrogate at lr 1e-9, the bias it was
    added for; that bias turned out not to be why stages collapsed (the std was; see train.probe)."""
    single_pass_mirror_loss: bool = True
    """SY: take the mirror loss from the means of the update's own forward over the augmented
    minibatch instead of rsl_rl's second actor pass over it — the same loss and gradient (tested),
    a third less arithmetic per update. False: rsl_rl's pass (the `g1bench train` reference)."""
    still_mean_steps: int = 0
    """Zero-command smoothness: after the PPO epochs, this many Adam steps (the update's learning rate,
    actor only) on mean over zero-command transitions t→t+1 of the rollout of |μ(o_t) − μ(o_t+1)|²,
    the deterministic actor's own step-to-step change (0: off). Why: the DR actors keep tapping at a
    zero command (ankle pitch |q̇| RMS 1.1 rad/s, never at rest by the soft stop's test), and a reward
    on joint speed, which the exploration noise pays as much as the mean, taught the actor to move
    less everywhere (stage H NOTES). This acts on the mean alone, where it is asked for."""
    freeze_normalizer: bool = False
    """Keep the observation normalizers' statistics fixed (staged training from a trained policy: new
    statistics re-scale the inputs the actor was trained on, which changes the policy faster than a
    small learning rate can follow)."""

    def __post_init__(self) -> None:
        if not 0.0 < self.learning_rate_min <= self.learning_rate <= self.learning_rate_max:
            raise ValueError(
                f"PpoConfig: expected learning_rate_min <= learning_rate <= learning_rate_max, got "
                f"{self.learning_rate_min}, {self.learning_rate}, {self.learning_rate_max}"
            )
        if self.num_learning_epochs < 1 or self.num_mini_batches < 1:
            raise ValueError("PpoConfig: num_learning_epochs and num_mini_batches must be >= 1")
        if not self.init_noise_std > 0.0:
            raise ValueError(f"PpoConfig.init_noise_std={self.init_noise_std}; expected > 0")


@dataclass(frozen=True, kw_only=True)
class TrainConfig:
    """One training run."""

    num_envs: int = 256
    """Parallel environments (paper: 4096; see the module docstring)."""
    num_threads: int = 2
    """Worker threads stepping the simulators (MuJoCo releases the GIL in mj_step) and torch threads."""
    num_steps_per_env: int = 24
    """Rollout length per iteration (paper: 24)."""
    iterations: int = 10000
    """PPO iterations to run in total (paper: 10,000); a resumed run continues up to this count."""
    seed: int = 42
    """Seeds the simulators' draws, the command sampler and torch (paper seeds: 42, 1234, 2026, 3407)."""
    checkpoint_interval_iterations: int = 50
    """Write `checkpoint_latest.pt` this often (≈ 4 min here) and on SIGTERM/SIGINT."""
    keep_every_iterations: int = 1000
    """Also keep `checkpoint_<it>.pt` this often (a history to pick from)."""
    run_checks: bool = True
    """After each checkpoint, run the deterministic ±0.3 directional checks (≈ 1 % of wall time) into checks.jsonl."""
    torch_threads: int = 0
    """Torch (learner) threads; 0 = num_threads. 1 avoids OpenMP stalls on a crowded machine."""
    critic_warmup_iterations: int = 0
    """First iterations of this run in which only the critic learns (the actor is restored after each update):
    for a stage started from a shipped policy whose critic is gone."""
    env: EnvConfig = field(default_factory=EnvConfig)
    """The MDP."""
    ppo: PpoConfig = field(default_factory=PpoConfig)
    """The learner."""

    def __post_init__(self) -> None:
        if self.num_envs < 1 or self.num_threads < 1 or self.num_steps_per_env < 1 or self.iterations < 0:
            raise ValueError(
                f"TrainConfig: num_envs={self.num_envs}, num_threads={self.num_threads}, "
                f"num_steps_per_env={self.num_steps_per_env}, iterations={self.iterations}; expected positive counts"
            )
        if self.num_envs * self.num_steps_per_env < self.ppo.num_mini_batches:
            raise ValueError("TrainConfig: fewer samples per iteration than minibatches")
        if self.checkpoint_interval_iterations < 1 or self.keep_every_iterations < 1:
            raise ValueError("TrainConfig: checkpoint intervals must be >= 1")


# ------------------------------------------------------------------------------------------
# JSON round trip (the run directory keeps the config a resume must use)
# ------------------------------------------------------------------------------------------


def to_dict(cfg) -> dict:
    """A JSON-able dict of a (nested) config dataclass; Paths become strings."""
    out = {}
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value):
            value = to_dict(value)
        elif isinstance(value, Path):
            value = str(value)
        out[f.name] = value
    return out


def _tuples(value):
    return tuple(_tuples(v) for v in value) if isinstance(value, list) else value


def from_dict(cls, data: dict):
    """Inverse of `to_dict` for `cls`; unknown keys raise ValueError, missing keys take defaults."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown config key(s) {unknown}; the run was made by another version")
    kwargs = {}
    for name, value in data.items():
        hint = hints[name]
        if dataclasses.is_dataclass(hint):
            value = from_dict(hint, value)
        elif hint is Path:
            value = Path(value)
        else:
            value = _tuples(value)
        kwargs[name] = value
    return cls(**kwargs)
