"""Training the paper's seated-locomotion policy in this project's own MuJoCo scene.

Layout (data flows down): `config` (frozen settings) → `rewards` (pure reward terms) →
`symmetry` (left/right mirror of observations and actions) → `env` (a vectorized environment over
`g1runtime.sim.physics.SeatedG1Sim` instances, rsl_rl's VecEnv) → `train` (the PPO loop, checkpoints,
logs, the CLI) → `export` (actor → ONNX with the policy contract embedded).

The actor observation is built by the runtime's own `g1runtime.policy.observations.ObservationBuilder`
from the policy contract `policies/stay_seated_g1.toml`, so what the policy sees in training is what
the runtime gives it on the robot. Needs the `train` extra (torch, rsl-rl-lib, onnx).
"""
