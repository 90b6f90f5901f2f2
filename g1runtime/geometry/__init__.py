"""Rotation maths shared by the runtime, the mirror, telemetry and evaluation (numpy only, no MuJoCo)."""
