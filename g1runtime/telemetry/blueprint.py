"""The layout shipped with every recording and live view, so a run reads the same at every load.

    ┌───────────────────────────────┬──────────────────────────────┐
    │ 3D: robot on the chair        │ vx: command vs measured      │
    │ (seen from the chair's frame) │ vy: command vs measured      │
    │                               │ wz: command vs measured      │
    │                               ├──────────────────────────────┤
    │                               │ tabs: joints q legs / waist /│
    │                               │ arms, τ legs / waist / arms, │
    ├───────────────────────────────┤ loop timing                  │
    │ state machine + faults        ├──────────────┬───────────────┤
    │ (timeline) | log              │ power W      │ charge %      │
    └───────────────────────────────┴──────────────┴───────────────┘

Without the mirror's scene (the real robot) the 3D view is left out and the plots take the width.
Plots show the last `window_s` seconds before the time cursor (the whole of a short file).
"""

from __future__ import annotations

import rerun.blueprint as rrb

from g1runtime.telemetry.columns import LOOP_TIME
from g1runtime.telemetry.rerun_sink import AXES, JOINT_GROUPS

TRACKED_ENTITY = "world/chair"
"""What the 3D view's eye follows (the chair's pose, logged at the scene rate)."""
_AXIS_TITLES = {
    "vx": "vx m/s: command vs measured",
    "vy": "vy m/s: command vs measured",
    "wz": "wz rad/s: command vs measured",
}


def build_blueprint(*, sim_scene: bool, window_s: float = 20.0) -> rrb.Blueprint:
    """The layout above; `sim_scene` adds the 3D view (mirror runs)."""
    window = rrb.VisibleTimeRange(
        LOOP_TIME,
        start=rrb.TimeRangeBoundary.cursor_relative(seconds=-window_s),
        end=rrb.TimeRangeBoundary.cursor_relative(),
    )

    def plot(name: str, contents: list[str]) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(name=name, contents=contents, time_ranges=window)

    velocity = rrb.Vertical(*[plot(_AXIS_TITLES[a], [f"base/velocity/{a}/**"]) for a in AXES], name="velocity")
    joints = rrb.Tabs(
        *[plot(f"{group} q (rad)", [f"joints/{group}/q"]) for group in JOINT_GROUPS],
        *[plot(f"{group} τ (N·m)", [f"joints/{group}/tau_est"]) for group in JOINT_GROUPS],
        plot("loop timing (µs)", ["loop/timing_us"]),
        name="joints",
    )
    power = rrb.Horizontal(
        plot("battery power (W)", ["battery/power_w"]), plot("state of charge (%)", ["battery/soc_pct"]), name="battery"
    )
    right = rrb.Vertical(velocity, joints, power, row_shares=[3, 2.2, 1])
    status = rrb.Horizontal(
        rrb.StateTimelineView(
            name="state machine and faults", contents=["state/machine", "state/faults"], time_ranges=window
        ),
        rrb.TextLogView(name="transitions", contents=["state/log"]),
        column_shares=[3, 2],
    )
    panels = (
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=LOOP_TIME),
    )
    if not sim_scene:
        return rrb.Blueprint(rrb.Vertical(right, status, row_shares=[5, 1]), *panels)
    # The view's space is the chair's own frame: the eye stays behind and beside the chair however
    # far it rolls or turns (a camera fixed in the world loses the robot after a few metres: an
    # eye that only *tracks* world/chair keeps its place and lets the robot shrink in the distance).
    scene = rrb.Spatial3DView(
        name="robot on the chair",
        origin=TRACKED_ENTITY,
        contents=["world/**"],
        eye_controls=rrb.EyeControls3D(
            kind="Orbital", tracking_entity=TRACKED_ENTITY, position=[-1.9, -2.1, 1.4], look_target=[0.1, 0.0, 0.5]
        ),
        line_grid=rrb.LineGrid3D(visible=True, spacing=1.0),
    )
    left = rrb.Vertical(scene, status, row_shares=[4, 1])
    return rrb.Blueprint(rrb.Horizontal(left, right, column_shares=[1.2, 1]), *panels)
