"""The trainer's tracking statistics: which ticks count as settled, and the first second after a change."""

from types import SimpleNamespace

import numpy as np
import pytest

from g1runtime.train.commands import AXIS, BOX, ZERO
from g1runtime.train.metrics import TrainingMetrics

DT_S = 0.02


def _step(metrics: TrainingMetrics, *, twist, command, mode, age) -> None:
    b = len(mode)
    flags = np.zeros(b, dtype=bool)
    metrics.add(
        reward=np.zeros(b),
        terms={},
        twist=np.asarray(twist, dtype=float),
        twist_filtered=np.asarray(twist, dtype=float),
        seat_offset_xy=np.zeros((b, 2)),
        commands=SimpleNamespace(
            command=np.asarray(command, dtype=float),
            mode=np.asarray(mode),
            direction=np.full(b, -1),
            age=np.asarray(age),
        ),
        episode_length=np.zeros(b, dtype=np.int64),
        terminated=flags,
        time_out=flags,
        reasons={"tilt": flags, "seat_lost": flags, "diverged": flags},
    )


def test_the_first_second_after_a_change_is_its_own_statistic():
    """1 m/s off for the first second, then on target: the settled RMSE hides that lag, the transient shows it."""
    metrics = TrainingMetrics(DT_S)
    settle = round(1.0 / DT_S)
    for age in range(2 * settle):
        lagging = age < settle
        _step(
            metrics,
            twist=[[0.0 if lagging else 1.0, 0.0, 0.0], [0.0, 0.0, 0.0]],
            command=[[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]],
            mode=[BOX, ZERO],
            age=[age, age],
        )
    summary, _, _ = metrics.pop()
    assert summary["tracking_rmse"]["vx"] == pytest.approx(0.0)
    # Half of the transient ticks (the BOX env's) are 1 m/s off; the ZERO env's are on target. Summaries keep 4 places.
    assert summary["tracking_rmse_transient"]["vx"] == pytest.approx(np.sqrt(0.5), abs=1e-4)
    assert summary["tracking_rmse_transient"]["vy"] == pytest.approx(0.0)


def test_a_settled_error_does_not_reach_the_transient_statistic():
    metrics = TrainingMetrics(DT_S)
    _step(metrics, twist=[[0.0, 0.2, 0.0]], command=[[0.0, 0.5, 0.0]], mode=[AXIS], age=[500])
    summary, _, _ = metrics.pop()
    assert summary["tracking_rmse"]["vy"] == pytest.approx(0.3, abs=1e-4)
    assert summary["tracking_rmse_transient"] == {"vx": 0.0, "vy": 0.0, "wz": 0.0}
