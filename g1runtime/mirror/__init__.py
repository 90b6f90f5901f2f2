"""The MuJoCo mirror node (`g1sim`): the simulated G1 as the wire sees it.

`sim/` is the physics scene (model, chair, poses, motors, physics, battery, thermal); this package
puts it behind the robot's topics: the command filter (what the G1's firmware accepts), the
state writer (LowState_, IMU, BMS, truth), the virtual remote, the single-writer report, the
viewer, and the profiles of other simulator peers.
"""
