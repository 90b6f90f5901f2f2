"""`g1power`: record battery-side power from the wire, and compare postures (the paper's appendix).

    g1power log --duration 60 --label seated -o seated.csv                    # g1sim defaults: lo, domain 1
    g1power log --duration 60 --label standing -o standing.csv --iface enp3s0 --domain 0   # the G1
    g1power compare standing.csv seated.csv --plot power.png --json power.json

`log` is a read-only observer (it publishes nothing): it subscribes to rt/lf/bmsstate and writes
t_s,voltage_v,current_a,power_w,soc_pct (+ pack_temp_c, label) per sample; power is volts × amps,
positive while discharging (firmware_msgs.bms; --discharge-sign -1 for a BMS that reports
discharge as negative current). `compare` prints mean ± std power per file, the difference
(second − first), and the constant-power runtime of a full pack (default 421.2 Wh).
Exit status: 0 ok, 1 error (no samples, unusable CSV), 2 bad usage.
"""

from __future__ import annotations

import json
import logging
import math
import sys
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import TextIO

from g1runtime import power
from g1runtime.backends.single_writer import StateSourceGuard, WriterSession, state_sources
from g1runtime.commandline.options import (
    POSITIVE_S,
    CliParser,
    add_verbose,
    add_wire_options,
    configure_logging,
    number,
    wire_options,
)
from g1runtime.system.process import watch_lifeline
from g1runtime.transport import Role, Topic, TransportError, open_transport

log = logging.getLogger("g1power")

EXIT_OK, EXIT_ERROR, EXIT_USAGE = 0, 1, 2
SOURCE_SETTLE_S = 0.5
"""Discovery time after the monitor opened before "one writer of the BMS state" is believed."""


@dataclass(frozen=True, kw_only=True)
class LogConfig:
    """What `g1power log` records, from where."""

    output: Path
    """CSV to write (parent folders are created)."""
    label: str
    """Name of the trial (e.g. seated, standing)."""
    duration_s: float = 60.0
    """Record this long after the first sample (by the `time_source` clock)."""
    time_source: str = "wall"
    """"wall" (receive time) or "sim" (a lockstep mirror's simulated time, from sim/truth)."""
    max_samples: int | None = None
    """Stop earlier after this many samples (e.g. a lockstep mirror, faster than real time)."""
    transport: str = "dds"
    iface: str = "lo"
    """DDS interface (g1sim: lo; the G1: the NIC on 192.168.123.x)."""
    domain: int = 1
    """DDS domain (g1sim default 1; the G1: 0)."""
    zenoh_connect: tuple[str, ...] = ()
    zenoh_mode: str = "peer"
    discharge_sign: int = 1
    """-1 for a BMS that reports discharge as negative current."""
    first_sample_timeout_s: float = 10.0
    """Give up when no BmsState_ arrives within this long (and stop when the stream pauses this long)."""

    def __post_init__(self):
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError(f"--duration {self.duration_s}: expected a positive number of seconds")
        if self.max_samples is not None and self.max_samples < 1:
            raise ValueError(f"--samples {self.max_samples}: expected at least 1")
        if self.transport not in ("dds", "zenoh"):
            raise ValueError(f"--transport {self.transport!r}: expected dds or zenoh")
        if self.discharge_sign not in (1, -1):
            raise ValueError(f"--discharge-sign {self.discharge_sign}: expected 1 or -1")
        if self.time_source not in power.TIME_SOURCES:
            raise ValueError(f"--time-source {self.time_source!r}: expected one of {', '.join(power.TIME_SOURCES)}")
        if not self.label or any(c in self.label for c in ",\n\r"):
            raise ValueError(f"--label {self.label!r}: expected a non-empty name without commas or newlines")
        if not self.first_sample_timeout_s > 0:
            raise ValueError(f"--first-sample-timeout {self.first_sample_timeout_s}: expected > 0")

    def wire_description(self) -> str:
        if self.transport == "dds":
            return f"dds iface={self.iface} domain={self.domain}"
        return f"zenoh mode={self.zenoh_mode} connect={','.join(self.zenoh_connect) or 'default'}"


@dataclass(frozen=True, kw_only=True)
class CompareConfig:
    """What `g1power compare` compares and where it writes."""

    first: Path
    second: Path
    battery_wh: float = power.PAPER_BATTERY_WH
    plot: Path | None = None
    json_path: Path | None = None


class Progress:
    """A plain-text progress line on stderr: redrawn in place on a terminal, every 10 s otherwise."""

    def __init__(self, stream: TextIO, total_s: float, *, width: int = 30):
        self._stream, self._total, self._width = stream, total_s, width
        self._tty = stream.isatty()
        self._next = 0.0

    def update(self, elapsed_s: float, n: int, mean_w: float, *, final: bool = False) -> None:
        now = time.monotonic()
        if not final and now < self._next:
            return
        self._next = now + (0.5 if self._tty else 10.0)
        frac = min(max(elapsed_s / self._total, 0.0), 1.0)
        filled = int(round(frac * self._width))
        mean = f"{mean_w:7.2f} W" if n else "    — W"
        line = (
            f"[{'#' * filled}{'.' * (self._width - filled)}] {elapsed_s:6.1f}/{self._total:g} s  n={n:<5d} mean {mean}"
        )
        if self._tty:
            self._stream.write("\r" + line + ("\n" if final else ""))
        else:
            self._stream.write(line + "\n")
        self._stream.flush()


def _open_monitor(cfg: LogConfig):
    if cfg.transport == "dds":
        return open_transport("dds", Role.MONITOR, iface=cfg.iface, domain=cfg.domain)
    return open_transport("zenoh", Role.MONITOR, mode=cfg.zenoh_mode, connect=list(cfg.zenoh_connect) or None)


def run_log(cfg: LogConfig, *, stderr: TextIO = sys.stderr) -> int:
    """Record one trial; returns the exit status."""
    recorder = power.BmsRecorder(discharge_sign=cfg.discharge_sign, time_source=cfg.time_source)
    try:
        wire = _open_monitor(cfg)
    except TransportError as exc:
        print(f"g1power log: error: {exc}", file=stderr)
        return EXIT_ERROR
    opened_at = time.monotonic()
    with wire:
        if cfg.time_source == "sim":
            wire.add_listener(Topic.SIM_TRUTH, recorder.on_truth)
        wire.add_listener(Topic.BMS, recorder.on_sample)
        first = recorder.get(cfg.first_sample_timeout_s)
        if not first:
            clock = " stamped by sim/truth (is the other end the mirror?)" if cfg.time_source == "sim" else ""
            print(
                f"g1power log: error: no BmsState_ on {Topic.BMS.value}{clock} within {cfg.first_sample_timeout_s:g} s "
                f"({cfg.wire_description()}); check that the robot or the mirror runs and the --iface/--domain "
                "(g1sim: lo, domain 1 by default; the G1: its NIC, domain 0); nothing was written",
                file=stderr,
            )
            return EXIT_ERROR
        session = WriterSession.new()  # nothing of ours writes: every writer is another participant
        time.sleep(max(0.0, opened_at + SOURCE_SETTLE_S - time.monotonic()))  # discovery of every writer
        try:
            sources = state_sources(wire, session, (Topic.BMS,))
        except RuntimeError as exc:
            print(f"g1power log: error: {exc}".replace("nothing was sent", "nothing was written"), file=stderr)
            return EXIT_USAGE
        guard = StateSourceGuard(wire, session, sources)
        cfg.output.parent.mkdir(parents=True, exist_ok=True)
        progress = Progress(stderr, cfg.duration_s)
        t_note = (
            "receive time since the first sample, monotonic clock"
            if cfg.time_source == "wall"
            else "the mirror's simulated time (sim/truth) since the first sample"
        )
        with cfg.output.open("w", newline="") as stream:
            writer = power.PowerCsvWriter(
                stream,
                label=cfg.label,
                metadata={
                    "started_utc": datetime.now(UTC).isoformat(timespec="seconds"),
                    "source": f"{Topic.BMS.value} over {cfg.wire_description()}",
                    "convention": "power_w = voltage_v * current_a, positive while discharging "
                    f"(firmware_msgs.bms; discharge_sign={cfg.discharge_sign})",
                    "t_s": t_note,
                },
            )
            result = power.record_trial(
                recorder,
                writer,
                first=first,
                duration_s=cfg.duration_s,
                max_samples=cfg.max_samples,
                stall_timeout_s=cfg.first_sample_timeout_s,
                check_source=guard.check,
                on_progress=lambda elapsed, n, mean: progress.update(elapsed, n, mean),
            )
            progress.update(min(result.elapsed_s, cfg.duration_s), writer.n, writer.mean_w, final=True)
            gaps, median = power.find_gaps([s.t_s for s in result.samples])
            writer.finish(
                {
                    "samples": str(writer.n),
                    "mean_w": f"{writer.mean_w:.3f}",
                    "gaps": str(len(gaps)),
                    "interrupted": str(result.interrupted).lower(),
                    "stalled": str(result.stalled).lower(),
                    **({"second_source": result.source_problem} if result.source_problem else {}),
                }
            )
    verdict = "interrupted: " if result.interrupted else ""
    print(
        f"{verdict}{writer.n} samples over {result.elapsed_s:.1f} s ({cfg.time_source} time) → {cfg.output}; "
        f"mean {writer.mean_w:.2f} W (label {cfg.label})",
        file=stderr,
    )
    print(power.format_gaps(gaps, median), file=stderr)
    if result.stalled:
        print(
            f"warning: the sample stream stopped for more than {cfg.first_sample_timeout_s:g} s; the file ends there",
            file=stderr,
        )
    if recorder.malformed:
        print(f"warning: {recorder.malformed} malformed samples were dropped", file=stderr)
    if result.source_problem:
        print(f"g1power log: error: {result.source_problem}; the file ends where it appeared", file=stderr)
        return EXIT_ERROR
    return EXIT_OK


def run_compare(cfg: CompareConfig, *, stdout: TextIO = sys.stdout, stderr: TextIO = sys.stderr) -> int:
    """Compare two trials; returns the exit status."""
    try:
        runs = [power.read_run(cfg.first), power.read_run(cfg.second)]
        comparison = power.compare(*runs, battery_wh=cfg.battery_wh)
    except (power.PowerCsvError, ValueError) as exc:
        print(f"g1power compare: error: {exc}", file=stderr)
        return EXIT_ERROR
    stdout.write(power.format_comparison(comparison))
    if cfg.json_path is not None:
        cfg.json_path.parent.mkdir(parents=True, exist_ok=True)
        cfg.json_path.write_text(json.dumps(comparison.as_json(), indent=2) + "\n")
        stdout.write(f"json: {cfg.json_path}\n")
    if cfg.plot is not None:
        cfg.plot.parent.mkdir(parents=True, exist_ok=True)
        power.plot(runs, cfg.plot)
        stdout.write(f"plot: {cfg.plot}\n")
    return EXIT_OK


def _parser() -> CliParser:
    p = CliParser("g1power", __doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 1)[1])
    sub = p.add_subparsers(dest="command", required=True, parser_class=CliParser)
    lg = sub.add_parser("log", help="record BmsState_ power to a CSV")
    lg.add_argument("-o", "--output", type=Path, required=True, help="CSV file to write")
    lg.add_argument("--label", help="trial name (default: the output file's stem)")
    lg.add_argument("--duration", type=POSITIVE_S, default=60.0, help="seconds after the first sample")
    lg.add_argument(
        "--time-source",
        choices=power.TIME_SOURCES,
        default="wall",
        help="wall: receive time; sim: a lockstep mirror's simulated time (sim/truth)",
    )
    lg.add_argument("--samples", type=number(lo=1, integer=True), help="stop after this many samples")
    add_wire_options(lg, listen=False)
    lg.add_argument(
        "--discharge-sign",
        type=int,
        choices=(1, -1),
        default=1,
        help="-1 if the BMS reports discharge as negative current",
    )
    lg.add_argument(
        "--first-sample-timeout", type=POSITIVE_S, default=10.0, help="seconds to wait for the first sample"
    )
    add_verbose(lg)
    cp = sub.add_parser("compare", help="compare two recorded trials")
    cp.add_argument("first", type=Path, help="e.g. standing.csv")
    cp.add_argument("second", type=Path, help="e.g. seated.csv (deltas are second − first)")
    cp.add_argument(
        "--battery-wh",
        type=number(lo=0.0, lo_open=True, unit="Wh"),
        default=power.PAPER_BATTERY_WH,
        help="pack energy for the runtime extrapolation",
    )
    cp.add_argument("--plot", type=Path, help="write a PNG of power over time")
    cp.add_argument("--json", type=Path, dest="json_path", help="write the numbers as JSON")
    return p


def parse_args(argv: list[str] | None = None) -> LogConfig | CompareConfig:
    p = _parser()
    args = p.parse_args(argv)
    configure_logging(getattr(args, "verbose", False), quiet=True)
    try:
        if args.command == "log":
            wire = wire_options(args)
            return LogConfig(
                output=args.output,
                label=args.label or args.output.stem,
                duration_s=args.duration,
                max_samples=args.samples,
                time_source=args.time_source,
                transport=wire.transport,
                iface=wire.iface,
                domain=wire.resolved_domain(),
                zenoh_connect=wire.zenoh_connect,
                zenoh_mode=wire.zenoh_mode,
                discharge_sign=args.discharge_sign,
                first_sample_timeout_s=args.first_sample_timeout,
            )
        return CompareConfig(
            first=args.first, second=args.second, battery_wh=args.battery_wh, plot=args.plot, json_path=args.json_path
        )
    except ValueError as exc:
        p.error(str(exc))
        raise  # unreachable: p.error exits


def run(config: LogConfig | CompareConfig) -> int:
    """`log` or `compare`; returns the exit status."""
    watch_lifeline()  # started by a tool (power_dry_run): end with it
    if isinstance(config, LogConfig):
        return run_log(config)
    return run_compare(config)


def main(argv: list[str] | None = None) -> int:
    return run(parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
