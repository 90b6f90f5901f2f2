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

    def summary(self) -> dict:
        with self._lock:
            return {
                "truth_samples": self.samples,
                "pelvis_seat_dist_max_m": round(self.pelvis_seat_dist_max_m, 4),
                "tilt_max_deg": round(float(np.degrees(self.torso_tilt_max_rad)), 2),
                "pelvis_tilt_max_deg": round(float(np.degrees(self.pelvis_tilt_max_rad)), 2),
                "chair_tilt_max_deg": round(float(np.degrees(self.chair_tilt_max_rad)), 2),
                "seat_contact_fraction": round(self.seat_contact_samples / self.samples, 4) if self.samples else None,
            }
