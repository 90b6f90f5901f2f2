"""The control loop and everything it runs each tick; it never asks whether the robot is real.

decode → `observations` → policy → `safety` → encode, paced by `loop` (real time or lockstep),
sequenced by `state_machine` (PASSIVE → RAMP → HOLD → POLICY → DAMPING), fed by `commands`.
"""
