"""Battery-side power: record BmsState_ samples to CSV, and compare postures (the paper's appendix).

The paper's "Stationary Power Comparison" reports the mean battery-side power of one 60 s trial
per posture (111.06 W standing, 101.25 W seated) and extrapolates the runtime of a 421.2 Wh pack
at constant power (3.79 h vs 4.16 h, +22 min). `g1power log` records such a trial from the wire
(the real G1 or the MuJoCo mirror, the same bytes); `g1power compare` computes the numbers.

Units and sign. Volts and amperes come from `firmware_msgs.bms.power_from_bms`, the one
place that knows how BmsState_ carries them (pack voltage in mV in `bmsvoltage[0]`, current in
mA in `current`); this module never decodes those fields itself. Power is volts × amperes,
**positive while discharging**. Whether the real G1 reports discharge as positive current is not
verified (see power_fields); pass `discharge_sign=-1` (`g1power log --discharge-sign -1`) on a
robot whose current reads negative while it runs on battery.

CSV format (one file per trial; `#` lines are comments, `# key: value` ones metadata):

    # g1power log
    # label: seated
    t_s,voltage_v,current_a,power_w,soc_pct,pack_temp_c,label
    0.000000,46.812,2.163,101.254,90,25,seated

`t_s` is the receive time relative to the first sample (monotonic clock), or, recording a
lockstep mirror (`--time-source sim`), its simulated time. Files written by other tools load too
if they carry the five required columns.
"""

from __future__ import annotations

import logging
import math
import queue
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import TextIO

from firmware_msgs.bms import PACK_TEMPERATURE_SLOTS, power_from_bms
from firmware_msgs.codec import BMSSTATE, TRUTH, WireFormatError
from g1runtime.transport.base import Sample

log = logging.getLogger(__name__)

__all__ = [
    "PowerCsvError",
    "PowerSample",
    "sample_from_bms",
    "BmsRecorder",
    "PowerCsvWriter",
    "TrialResult",
    "record_trial",
    "REQUIRED_COLUMNS",
    "LOG_COLUMNS",
    "PAPER_BATTERY_WH",
    "GAP_FACTOR",
    "TIME_SOURCES",
]

REQUIRED_COLUMNS = ("t_s", "voltage_v", "current_a", "power_w", "soc_pct")
"""Columns every power CSV must have, in the order `g1power log` writes them."""
LOG_COLUMNS = (*REQUIRED_COLUMNS, "pack_temp_c", "label")
"""What `g1power log` writes."""
PAPER_BATTERY_WH = 421.2
"""The G1 pack energy the paper extrapolates with (13S, 9 Ah, 46.8 V nominal)."""
GAP_FACTOR = 3.0
"""An interval longer than this many median periods is reported as a gap."""


class PowerCsvError(ValueError):
    """A power CSV that cannot be used; the message names the file and what is wrong."""


@dataclass(frozen=True, kw_only=True, slots=True)
class PowerSample:
    """One battery reading, in SI units."""

    t_s: float
    """Receive time relative to the first sample of the trial."""
    voltage_v: float
    current_a: float
    """Positive while discharging (see the module docstring)."""
    power_w: float
    """voltage_v × current_a."""
    soc_pct: float
    pack_temp_c: float


def sample_from_bms(data: bytes, *, t_s: float, discharge_sign: int = 1) -> PowerSample:
    """A PowerSample from framed BmsState_ bytes; raises WireFormatError for bad bytes."""
    rec = BMSSTATE.decode(data)
    volts, amps, watts = power_from_bms(rec, discharge_sign=discharge_sign)
    return PowerSample(
        t_s=t_s,
        voltage_v=volts,
        current_a=amps,
        power_w=watts,
        soc_pct=float(rec["soc"]),
        pack_temp_c=float(rec["temperature"][PACK_TEMPERATURE_SLOTS[0]]),
    )


TIME_SOURCES = ("wall", "sim")


class BmsRecorder:
    """Transport listener for `Topic.BMS`: decodes each sample into a queue, never blocks.

    The listener runs on the transport's receive thread, so it only decodes (a few µs) and
    appends; the caller drains with `get(timeout_s)` and does the file I/O on its own thread.

    `time_source="wall"`: t_s is the receive time (monotonic). `"sim"`: t_s is the mirror's
    simulated time from its `sim/truth` (feed `on_truth` too) — for a lockstep mirror, which runs
    faster than real time; a BMS sample is stamped with the latest truth received before it (in
    lockstep the truth of the previous control step: 20 ms early), and samples before the first
    truth are skipped.
    """

    def __init__(self, *, discharge_sign: int = 1, time_source: str = "wall"):
        if discharge_sign not in (1, -1):
            raise ValueError(f"discharge_sign={discharge_sign!r}; expected 1 or -1")
        if time_source not in TIME_SOURCES:
            raise ValueError(f"time_source={time_source!r}; expected one of {', '.join(TIME_SOURCES)}")
        self.discharge_sign = discharge_sign
        self.time_source = time_source
        self._queue: queue.SimpleQueue[PowerSample] = queue.SimpleQueue()
        self._t0: float | None = None
        self._sim_time_s: float | None = None
        self.received = 0
        self.malformed = 0
        self.skipped_no_clock = 0

    def on_truth(self, sample: Sample) -> None:
        """Listener for `Topic.SIM_TRUTH` (time_source "sim")."""
        try:
            self._sim_time_s = float(TRUTH.decode(sample.data)["time_s"])
        except WireFormatError:
            self.malformed += 1

    def on_sample(self, sample: Sample) -> None:
        """Listener: `transport.add_listener(Topic.BMS, recorder.on_sample)`."""
        if self.time_source == "sim":
            now = self._sim_time_s
            if now is None:
                self.skipped_no_clock += 1
                return
        else:
            now = sample.t_recv_ns / 1e9
        if self._t0 is None:
            self._t0 = now
        try:
            s = sample_from_bms(sample.data, t_s=now - self._t0, discharge_sign=self.discharge_sign)
        except WireFormatError as exc:
            self.malformed += 1
            if self.malformed in (1, 10, 100) or self.malformed % 1000 == 0:
                log.warning("dropped BmsState_ (%d so far): %s", self.malformed, exc)
            return
        self.received += 1
        self._queue.put(s)

    def get(self, timeout_s: float) -> list[PowerSample]:
        """Samples received since the last call; waits up to `timeout_s` for the first one."""
        out: list[PowerSample] = []
        try:
            out.append(self._queue.get(timeout=max(timeout_s, 0.0)))
            while True:
                out.append(self._queue.get_nowait())
        except queue.Empty:
            pass
        return out


# --------------------------------------------------------------------------------------- writing


def _fmt(value: float, digits: int) -> str:
    return f"{value:.{digits}f}"


class PowerCsvWriter:
    """Writes a trial row by row (flushed per batch, so an interrupted run keeps its samples)."""

    def __init__(self, stream: TextIO, *, label: str, metadata: dict[str, str] | None = None):
        if not label or any(c in label for c in ",\n\r"):
            raise ValueError(f"label {label!r}: expected a non-empty name without commas or newlines")
        self.label = label
        self._stream = stream
        stream.write("# g1power log\n")
        stream.write(f"# label: {label}\n")
        for key, value in (metadata or {}).items():
            stream.write(f"# {key}: {value}\n")
        stream.write(",".join(LOG_COLUMNS) + "\n")
        self.n = 0
        self._sum_w = 0.0

    def write(self, samples: Iterable[PowerSample]) -> None:
        for s in samples:
            self._stream.write(
                ",".join(
                    (
                        _fmt(s.t_s, 6),
                        _fmt(s.voltage_v, 3),
                        _fmt(s.current_a, 3),
                        _fmt(s.power_w, 3),
                        _fmt(s.soc_pct, 1),
                        _fmt(s.pack_temp_c, 1),
                        self.label,
                    )
                )
                + "\n"
            )
            self.n += 1
            self._sum_w += s.power_w
        self._stream.flush()

    @property
    def mean_w(self) -> float:
        """Running mean power (nan before the first sample)."""
        return self._sum_w / self.n if self.n else math.nan

    def finish(self, summary: dict[str, str]) -> None:
        """A trailing `# end: ...` comment (ignored by the reader's columns)."""
        self._stream.write("# end: " + ", ".join(f"{k}={v}" for k, v in summary.items()) + "\n")
        self._stream.flush()


@dataclass(frozen=True, kw_only=True)
class TrialResult:
    """How a recording ended."""

    samples: tuple[PowerSample, ...]
    elapsed_s: float
    """By the recorder's clock (wall or simulated)."""
    interrupted: bool
    """Ctrl-C: the file holds what came before."""
    stalled: bool
    """The stream paused longer than the stall timeout: the file ends there."""
    source_problem: str | None = None
    """Why the samples could no longer be trusted (a second source appeared): the file ends there."""


def record_trial(
    recorder: BmsRecorder,
    writer: PowerCsvWriter,
    *,
    first: list[PowerSample],
    duration_s: float,
    max_samples: int | None = None,
    stall_timeout_s: float = 10.0,
    on_progress=None,
    clock=time.monotonic,
    check_source: Callable[[], str | None] = lambda: None,
) -> TrialResult:
    """Write samples from `recorder` (starting with `first`) until `duration_s` has passed.

    Wall clock: `duration_s` after the first sample. Simulated clock: until a sample at or past
    `duration_s` arrives, keeping exactly those in [0, duration_s] (a lockstep mirror runs faster
    than real time). Stops early after `max_samples`, on Ctrl-C, or when no sample arrives for
    `stall_timeout_s`, or when `check_source()` says the stream has another source now (the batch
    that came with it is not written). `on_progress(elapsed_s, n, mean_w)` is called after each batch.
    """
    sim_clock = recorder.time_source == "sim"
    t0 = clock()
    samples: list[PowerSample] = []
    batch, last_arrival = first, clock()
    interrupted = stalled = False
    problem: str | None = None
    elapsed = 0.0
    try:
        while True:
            problem = check_source()
            if problem is not None:
                break
            reached = False
            if sim_clock:  # 1 µs of slack: float sums of a 0.1 s grid land just beside the bound
                reached = bool(batch) and batch[-1].t_s >= duration_s - 1e-6
                batch = [s for s in batch if s.t_s <= duration_s + 1e-6]
            if max_samples is not None:
                batch = batch[: max_samples - writer.n]
            writer.write(batch)
            samples.extend(batch)
            elapsed = (samples[-1].t_s if samples else 0.0) if sim_clock else clock() - t0
            if on_progress is not None:
                on_progress(elapsed, writer.n, writer.mean_w)
            if (
                reached
                or (not sim_clock and elapsed >= duration_s)
                or (max_samples is not None and writer.n >= max_samples)
            ):
                break
            batch = recorder.get(0.2 if sim_clock else min(0.2, max(duration_s - elapsed, 0.0)))
            if batch:
                last_arrival = clock()
            elif clock() - last_arrival > stall_timeout_s:
                stalled = True
                break
    except KeyboardInterrupt:
        interrupted = True
    return TrialResult(
        samples=tuple(samples), elapsed_s=elapsed, interrupted=interrupted, stalled=stalled, source_problem=problem
    )
