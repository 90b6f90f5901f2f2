"""Reading power CSVs and the paper's stationary comparison: mean power, difference, runtime.

The CSV format and the sign convention are `g1runtime.power.record`'s (the writer owns them).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from g1runtime.power.record import GAP_FACTOR, PAPER_BATTERY_WH, REQUIRED_COLUMNS, PowerCsvError

log = logging.getLogger(__name__)

__all__ = [
    "PowerRun",
    "read_run",
    "parse_run",
    "Gap",
    "find_gaps",
    "runtime_h",
    "RunSummary",
    "summarize",
    "Comparison",
    "compare",
    "format_comparison",
    "format_gaps",
    "plot",
]


@dataclass(frozen=True, kw_only=True)
class PowerRun:
    """One recorded trial."""

    label: str
    path: Path
    t_s: np.ndarray
    """(n,) float64, s."""
    power_w: np.ndarray
    """(n,) float64, W, positive while discharging."""
    voltage_v: np.ndarray
    current_a: np.ndarray
    soc_pct: np.ndarray
    metadata: dict[str, str]
    """`# key: value` comment lines."""

    @property
    def n(self) -> int:
        return int(self.power_w.size)


def _expected_header() -> str:
    return ",".join(REQUIRED_COLUMNS)


def read_run(path: str | Path) -> PowerRun:
    """Load a power CSV; PowerCsvError says which file and what is missing or malformed."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise PowerCsvError(f"'{path}' does not exist; record one with `g1power log -o {path.name}`") from None
    return parse_run(text, path=path)


def parse_run(text: str, *, path: Path) -> PowerRun:
    """`read_run` on text already read (`path` names it in errors and is the fallback label)."""
    if not text.strip():
        raise PowerCsvError(
            f"'{path}' is empty; expected a g1power log CSV with the header "
            f"{_expected_header()} (record one with `g1power log`)"
        )
    metadata: dict[str, str] = {}
    body: list[tuple[int, str]] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped:
            continue
        if stripped.startswith("#"):
            key, sep, value = stripped[1:].partition(":")
            if sep and key.strip() and key.strip() not in metadata:
                metadata[key.strip()] = value.strip()
            continue
        body.append((lineno, line))
    if not body:
        raise PowerCsvError(f"'{path}' has no header line, only comments; expected the header {_expected_header()}")
    header = [h.strip() for h in next(csv.reader([body[0][1]]))]
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        raise PowerCsvError(
            f"'{path}' lacks column(s) {', '.join(missing)}; expected a header with "
            f"{_expected_header()} (got: {','.join(header)})"
        )
    if len(body) == 1:
        raise PowerCsvError(
            f"'{path}' holds no samples (a header, zero rows); the logger received "
            "nothing — check the transport, interface and domain, and record again"
        )
    col = {name: header.index(name) for name in header}
    values = {name: np.empty(len(body) - 1) for name in REQUIRED_COLUMNS}
    labels: list[str] = []
    for k, row in enumerate(csv.reader([b for _, b in body[1:]])):
        line_no = body[k + 1][0]
        if len(row) < len(header):
            raise PowerCsvError(f"'{path}' line {line_no}: {len(row)} fields, the header has {len(header)}")
        for name in REQUIRED_COLUMNS:
            raw = row[col[name]].strip()
            try:
                v = float(raw)
            except ValueError:
                raise PowerCsvError(f"'{path}' line {line_no}: {name}={raw!r} is not a number") from None
            if not math.isfinite(v):
                raise PowerCsvError(f"'{path}' line {line_no}: {name}={raw!r} is not finite")
            values[name][k] = v
        if "label" in col and row[col["label"]].strip():
            labels.append(row[col["label"]].strip())
    label = labels[0] if labels else metadata.get("label") or path.stem
    if len(set(labels)) > 1:
        log.warning("'%s' mixes labels %s; using '%s'", path, sorted(set(labels)), label)
    return PowerRun(
        label=label,
        path=path,
        t_s=values["t_s"],
        power_w=values["power_w"],
        voltage_v=values["voltage_v"],
        current_a=values["current_a"],
        soc_pct=values["soc_pct"],
        metadata=metadata,
    )


# -------------------------------------------------------------------------------------- analysis


@dataclass(frozen=True, kw_only=True)
class Gap:
    """An interval between two samples much longer than the usual period."""

    start_s: float
    """t_s of the sample before the gap."""
    duration_s: float


def find_gaps(t_s: Sequence[float] | np.ndarray, *, factor: float = GAP_FACTOR) -> tuple[tuple[Gap, ...], float]:
    """(gaps longer than `factor` × the median period, the median period); none below 3 samples."""
    t = np.asarray(t_s, dtype=np.float64)
    if t.size < 3:
        return (), math.nan
    dt = np.diff(t)
    median = float(np.median(dt))
    if not median > 0:
        return (), median
    idx = np.flatnonzero(dt > factor * median)
    return tuple(Gap(start_s=float(t[i]), duration_s=float(dt[i])) for i in idx), median


def runtime_h(battery_wh: float, mean_w: float) -> float:
    """Constant-power runtime of a full `battery_wh` pack at `mean_w`, hours."""
    if not (math.isfinite(battery_wh) and battery_wh > 0):
        raise ValueError(f"battery energy {battery_wh!r} Wh; expected a positive number (the G1: {PAPER_BATTERY_WH})")
    if not (math.isfinite(mean_w) and mean_w > 0):
        raise ValueError(
            f"mean power {mean_w!r} W: a runtime needs a positive (discharging) mean; "
            "if the robot was on battery, its BMS may report discharge as negative — "
            "record with --discharge-sign -1"
        )
    return battery_wh / mean_w


@dataclass(frozen=True, kw_only=True)
class RunSummary:
    """Mean and spread of one trial and its extrapolated runtime."""

    label: str
    mean_w: float
    std_w: float
    """Sample standard deviation (ddof 1; 0 for a single sample)."""
    n: int
    runtime_h: float
    duration_s: float
    """Span of t_s."""
    gaps: tuple[Gap, ...]


def summarize(run: PowerRun, *, battery_wh: float = PAPER_BATTERY_WH) -> RunSummary:
    if run.n == 0:
        raise PowerCsvError(f"'{run.path}' holds no samples")
    mean = float(np.mean(run.power_w))
    std = float(np.std(run.power_w, ddof=1)) if run.n > 1 else 0.0
    gaps, _ = find_gaps(run.t_s)
    return RunSummary(
        label=run.label,
        mean_w=mean,
        std_w=std,
        n=run.n,
        runtime_h=runtime_h(battery_wh, mean),
        duration_s=float(run.t_s[-1] - run.t_s[0]),
        gaps=gaps,
    )


@dataclass(frozen=True, kw_only=True)
class Comparison:
    """Two trials side by side; deltas are *second minus first* (e.g. seated − standing)."""

    first: RunSummary
    second: RunSummary
    battery_wh: float

    @property
    def delta_w(self) -> float:
        return self.second.mean_w - self.first.mean_w

    @property
    def delta_runtime_min(self) -> float:
        return (self.second.runtime_h - self.first.runtime_h) * 60.0

    def as_json(self) -> dict:
        """`{"runs": {label: {mean_w, std_w, runtime_h, n}}, "delta_w", "delta_runtime_min", "battery_wh"}`."""
        return {
            "runs": {
                s.label: {"mean_w": s.mean_w, "std_w": s.std_w, "runtime_h": s.runtime_h, "n": s.n}
                for s in (self.first, self.second)
            },
            "delta_w": self.delta_w,
            "delta_runtime_min": self.delta_runtime_min,
            "battery_wh": self.battery_wh,
        }


def _unique_labels(runs: Sequence[PowerRun]) -> list[str]:
    labels = [r.label for r in runs]
    if len(set(labels)) == len(labels):
        return labels
    return [f"{r.label} ({r.path.name})" for r in runs]


def compare(first: PowerRun, second: PowerRun, *, battery_wh: float = PAPER_BATTERY_WH) -> Comparison:
    """Compare two trials (labels made unique with the file name if they clash)."""
    a, b = (summarize(r, battery_wh=battery_wh) for r in (first, second))
    la, lb = _unique_labels((first, second))
    if (la, lb) != (a.label, b.label):
        a, b = dataclasses.replace(a, label=la), dataclasses.replace(b, label=lb)
    return Comparison(first=a, second=b, battery_wh=battery_wh)


def format_comparison(c: Comparison) -> str:
    """The human-readable report `g1power compare` prints."""
    width = max(len(c.first.label), len(c.second.label), 5)
    out = io.StringIO()
    for s in (c.first, c.second):
        out.write(
            f"{s.label:<{width}}  {s.mean_w:8.2f} ± {s.std_w:5.2f} W  (n={s.n}, {s.duration_s:.1f} s)"
            f"  runtime {s.runtime_h:.2f} h\n"
        )
        if s.gaps:
            out.write(f"{'':<{width}}  warning: {len(s.gaps)} gap(s) in the sample stream\n")
    out.write(
        f"{c.second.label} − {c.first.label}: {c.delta_w:+.2f} W, runtime {c.delta_runtime_min:+.1f} min "
        f"({c.delta_runtime_min:+.0f} min; {c.battery_wh:g} Wh pack, constant-power extrapolation)\n"
    )
    return out.getvalue()


def format_gaps(gaps: Sequence[Gap], median_period_s: float, *, factor: float = GAP_FACTOR) -> str:
    if not gaps:
        if math.isnan(median_period_s):
            return "too few samples to judge gaps"
        return f"no gaps (median period {median_period_s * 1e3:.1f} ms)"
    worst = sorted(gaps, key=lambda g: -g.duration_s)[:5]
    listed = ", ".join(f"{g.duration_s * 1e3:.0f} ms after t={g.start_s:.2f} s" for g in worst)
    more = f" (+{len(gaps) - len(worst)} more)" if len(gaps) > len(worst) else ""
    return (
        f"{len(gaps)} gap(s) longer than {factor:g}× the median period {median_period_s * 1e3:.1f} ms: {listed}{more}"
    )


def plot(runs: Sequence[PowerRun], path: str | Path, *, title: str = "Battery-side power") -> None:
    """Power over time for each run, dotted lines at the means (Agg, no display needed)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.0, 3.6), dpi=150)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for run, label in zip(runs, _unique_labels(runs)):
        (line,) = ax.plot(run.t_s, run.power_w, linewidth=1.0, label=f"{label} (mean {np.mean(run.power_w):.2f} W)")
        ax.axhline(float(np.mean(run.power_w)), linestyle=":", linewidth=1.5, color=line.get_color())
    ax.set_xlabel("time (s)")
    ax.set_ylabel("power (W)")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(str(path))
