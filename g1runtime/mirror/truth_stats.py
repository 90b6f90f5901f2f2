"""Running statistics of the mirror's ground truth (`sim/truth`), for run summaries.

The control loop never reads ground truth; `g1run` collects these beside it, from the wire, only
when the other end is the mirror, to say whether a dry run stayed seated.
"""

from __future__ import annotations

import threading

import numpy as np

from firmware_msgs.codec import TRUTH, WireFormatError
from g1runtime.transport.base import Sample


class SeatStats:
    """Max pelvis displacement on the seat, max tilts (torso: `tilt_max_deg`; pelvis; chair), seat-contact
    fraction. Thread-safe."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._origin: np.ndarray | None = None
        self.samples = 0
        self.seat_contact_samples = 0
        self.pelvis_seat_dist_max_m = 0.0
        self.torso_tilt_max_rad = 0.0
        self.pelvis_tilt_max_rad = 0.0
        self.chair_tilt_max_rad = 0.0
        self.twist = np.zeros(3)
        """The latest pelvis twist [vx, vy m/s (heading frame), wz rad/s]."""
        self.chair_path_m = 0.0
        self._chair_start: np.ndarray | None = None
        self._chair_xy: np.ndarray | None = None

    def on_sample(self, sample: Sample) -> None:
        """Transport listener for Topic.SIM_TRUTH."""
        try:
            rec = TRUTH.decode(sample.data)
        except WireFormatError:
            return
        xy = rec["pelvis_in_seat_xy_m"].astype(np.float64)
        with self._lock:
            if self._origin is None:
                self._origin = xy.copy()
            self.samples += 1
            self.seat_contact_samples += int(rec["seat_contact"])
            self.pelvis_seat_dist_max_m = max(self.pelvis_seat_dist_max_m, float(np.linalg.norm(xy - self._origin)))
            self.torso_tilt_max_rad = max(self.torso_tilt_max_rad, float(rec["torso_tilt_rad"]))
            self.pelvis_tilt_max_rad = max(self.pelvis_tilt_max_rad, float(rec["pelvis_tilt_rad"]))
            self.chair_tilt_max_rad = max(self.chair_tilt_max_rad, float(rec["chair_tilt_rad"]))
            self.twist = rec["pelvis_twist_heading"].astype(np.float64)
            chair = rec["chair_pos_m"][:2].astype(np.float64)
            if self._chair_xy is not None:
                self.chair_path_m += float(np.linalg.norm(chair - self._chair_xy))
            else:
                self._chair_start = chair
            self._chair_xy = chair

    def summary(self) -> dict:
        with self._lock:
            return {
                "truth_samples": self.samples,
                "pelvis_seat_dist_max_m": round(self.pelvis_seat_dist_max_m, 4),
                "tilt_max_deg": round(float(np.degrees(self.torso_tilt_max_rad)), 2),
                "pelvis_tilt_max_deg": round(float(np.degrees(self.pelvis_tilt_max_rad)), 2),
                "chair_tilt_max_deg": round(float(np.degrees(self.chair_tilt_max_rad)), 2),
                "seat_contact_fraction": round(self.seat_contact_samples / self.samples, 4) if self.samples else None,
                "chair_path_m": round(self.chair_path_m, 3),
                "chair_net_m": round(float(np.linalg.norm(self._chair_xy - self._chair_start)), 3)
                if self._chair_xy is not None and self._chair_start is not None
                else None,
            }

    def latest_twist(self) -> np.ndarray:
        with self._lock:
            return self.twist


class LegStats:
    """How the chair followed each command leg: a loop hook (cheap: reads the latest truth twist).

    A leg is a run of driven ticks with one command. Its mean twist and its RMSE per axis are taken
    after `warmup_s` (the chair needs a moment to get going): what a dry run shows a newcomer.
    """

    def __init__(self, seat: SeatStats, *, warmup_s: float = 1.0):
        self._seat, self._warmup_s = seat, warmup_s
        self.legs: list[dict] = []
        self._command: tuple[float, ...] | None = None

    def on_tick(self, record) -> None:
        """Loop hook (`TickRecord`)."""
        if record.state != "POLICY":
            self._command = None
            return
        command = tuple(float(v) for v in record.command)
        if command != self._command:
            self._command = command
            self.legs.append({"command": command, "t0": record.t, "n": 0, "sum": np.zeros(3), "sq": np.zeros(3)})
        leg = self.legs[-1]
        if record.t - leg["t0"] >= self._warmup_s - 1e-9:
            twist = self._seat.latest_twist()
            leg["n"] += 1
            leg["sum"] += twist
            leg["sq"] += np.square(twist - np.asarray(command))
        leg["t1"] = record.t

    def summary(self) -> list[dict]:
        return [
            {
                "command": list(leg["command"]),
                "duration_s": round(leg.get("t1", leg["t0"]) - leg["t0"], 2),
                "mean_twist": np.round(leg["sum"] / leg["n"], 3).tolist() if leg["n"] else None,
                "rmse": np.round(np.sqrt(leg["sq"] / leg["n"]), 3).tolist() if leg["n"] else None,
            }
            for leg in self.legs
            if leg.get("t1", leg["t0"]) > leg["t0"]
        ]
