"""The camera of the mirror's MuJoCo window: it tracks the chair, so the robot stays in view.

MuJoCo's default free camera looks at the scene's centre; once the chair rolls a metre or two the
robot leaves the picture. A tracking camera (`mjCAMERA_TRACKING`) keeps its offset to a body's
centre of mass while letting the user orbit and zoom around it; tracking the chair's base body
follows the robot on its seat without the bobbing of the pelvis.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco

from g1runtime.sim.model import SceneIndex


@dataclass(frozen=True, kw_only=True)
class ChaseCamera:
    """Where the tracking camera sits relative to the chair."""

    distance_m: float = 3.0
    """From the tracked point (the chair base's centre of mass)."""
    azimuth_deg: float = 135.0
    """Around the vertical axis, MuJoCo's convention (0 looks along +x)."""
    elevation_deg: float = -20.0
    """Negative looks down."""

    def __post_init__(self) -> None:
        if not self.distance_m > 0:
            raise ValueError(f"ChaseCamera.distance_m={self.distance_m}; expected > 0")
        if not -90.0 <= self.elevation_deg <= 90.0:
            raise ValueError(f"ChaseCamera.elevation_deg={self.elevation_deg}; expected -90..90")


def track_chair(cam: mujoco.MjvCamera, model: mujoco.MjModel, config: ChaseCamera = ChaseCamera()) -> int:
    """Make `cam` a tracking camera on the chair's base body; returns that body's id.

    MuJoCo then puts `cam.lookat` on that body's subtree centre of mass at every scene update.
    """
    body = SceneIndex.from_model(model).chair_base_body
    cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    cam.trackbodyid = body
    cam.fixedcamid = -1
    cam.distance = config.distance_m
    cam.azimuth = config.azimuth_deg
    cam.elevation = config.elevation_deg
    return body
