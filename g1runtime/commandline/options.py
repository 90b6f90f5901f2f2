"""What every g1* command shares: the argument parser, the wire options, logging and progress.

Every command has the same shape (zenoh-python's examples/common): `parse_args(argv)` builds a
frozen config (bad input: one line naming the flag and what is valid, exit status 2, no
traceback, no usage dump), `run(config)` does the work and returns the exit status, and
`main(argv) = run(parse_args(argv))`. Options are defined here once, with one set of defaults:

    --transport dds|zenoh   dds
    --iface IFACE           lo            (the real robot: its NIC on 192.168.123.x)
    --domain N              1, Unitree's simulators' domain (the robot: 0); a command that starts
                            its own mirror picks a private domain unless given one
    --zenoh-connect EP      the controller/monitor default, tcp/127.0.0.1:7447 (repeatable)
    --zenoh-listen EP       the robot/mirror default, tcp/127.0.0.1:7447 (repeatable)
    --zenoh-mode peer|client

Logs: one format for all commands (`LOG_FORMAT`). Progress: a rich bar on a terminal; in a log
file or pipe nothing until the end, then one summary line.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NoReturn, TextIO

from g1runtime.transport.dds_domains import PRIVATE_DOMAINS, private_domain

if TYPE_CHECKING:  # rich is loaded only when a bar is drawn on a terminal
    from rich.progress import Progress as RichProgress
    from rich.progress import TaskID

LOG_FORMAT = "%(asctime)s %(levelname).1s %(name)s: %(message)s"
LOG_DATEFMT = "%H:%M:%S"
EXIT_OK, EXIT_ERROR, EXIT_USAGE = 0, 1, 2

TRANSPORTS = ("dds", "zenoh")
DEFAULT_IFACE = "lo"
SIM_DOMAIN = 1
"""DDS domain of Unitree's simulators and of g1sim; the real robot is on 0."""
ROBOT_DOMAIN = 0


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """The module docstring as written, and every option's default in its help line."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if "default" in text or action.default in (None, False, argparse.SUPPRESS) or action.option_strings == []:
            return text
        if action.default == [] or isinstance(action, argparse._HelpAction):
            return text
        return f"{text} (default: %(default)s)" if text else "(default: %(default)s)"

    def _format_action(self, action: argparse.Action) -> str:
        if action.help is None and action.option_strings and action.default not in (None, False, [], argparse.SUPPRESS):
            action.help = "(default: %(default)s)"  # an option without help text still shows its default
        return super()._format_action(action)


class CliParser(argparse.ArgumentParser):
    """argparse with one-line errors: `prog: error: what (see prog --help)`, exit status 2."""

    def __init__(self, prog: str | None = None, doc: str | None = None, **kwargs: Any):
        kwargs.setdefault("formatter_class", HelpFormatter)
        if doc is not None:
            kwargs.setdefault("description", doc)
        super().__init__(prog=prog, **kwargs)

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {' '.join(message.split())} (see {self.prog} --help)\n")


def number(
    *, lo: float = -math.inf, hi: float = math.inf, integer: bool = False, lo_open: bool = False, unit: str = ""
) -> Callable[[str], float]:
    """An argparse `type`: a finite number in [lo, hi] (or (lo, hi]); argparse names the flag."""
    kind = "an integer" if integer else "a number"
    lo_text = "-inf" if lo == -math.inf else f"{lo:g}"
    hi_text = "inf" if hi == math.inf else f"{hi:g}"
    valid = f"{'(' if lo_open else '['}{lo_text}, {hi_text}{')' if hi == math.inf else ']'}{' ' + unit if unit else ''}"

    def parse(text: str) -> float:
        try:
            value = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: expected {kind} in {valid}") from None
        if not math.isfinite(value) or value < lo or value > hi or (lo_open and value == lo):
            raise argparse.ArgumentTypeError(f"{text}: expected {kind} in {valid}")
        return value

    parse.__name__ = "integer" if integer else "number"
    return parse


POSITIVE_S = number(lo=0.0, lo_open=True, unit="s")
"""A duration: (0, inf) seconds."""


# ---------------------------------------------------------------------------------------- wire
@dataclass(frozen=True, kw_only=True)
class WireOptions:
    """The wire options of a command, as given (see the module docstring for the defaults)."""

    transport: str = "dds"
    iface: str = DEFAULT_IFACE
    domain: int | None = SIM_DOMAIN
    """None: the command picks a private domain (it starts its own mirror)."""
    zenoh_connect: tuple[str, ...] = ()
    """Empty: the transport's default (tcp/127.0.0.1:7447 for a controller or monitor)."""
    zenoh_listen: tuple[str, ...] = ()
    """Empty: the transport's default (the robot/mirror listens on tcp/127.0.0.1:7447)."""
    zenoh_mode: str = "peer"

    def __post_init__(self) -> None:
        if self.transport not in TRANSPORTS:
            raise ValueError(f"--transport {self.transport!r}: expected one of {', '.join(TRANSPORTS)}")

    def resolved_domain(self) -> int:
        """The domain to use: the given one, or a free private one, claimed for this process's life."""
        if self.domain is not None:
            return self.domain
        return private_domain()

    def transport_options(self, *, domain: int | None = None) -> dict[str, Any]:
        """Keyword arguments for `open_transport(self.transport, role, **...)`."""
        if self.transport == "dds":
            return {"iface": self.iface, "domain": self.resolved_domain() if domain is None else domain}
        opts: dict[str, Any] = {"mode": self.zenoh_mode}
        if self.zenoh_connect:
            opts["connect"] = list(self.zenoh_connect)
        if self.zenoh_listen:
            opts["listen"] = list(self.zenoh_listen)
        return opts


def add_wire_options(
    p: argparse.ArgumentParser,
    *,
    own_mirror: bool = False,
    listen: bool = True,
    zenoh_mode: bool = True,
    iface_default: str | None = DEFAULT_IFACE,
    domain_help: str | None = None,
    iface_help: str | None = None,
) -> None:
    """--transport, --iface, --domain, --zenoh-connect, --zenoh-listen, --zenoh-mode.

    `own_mirror`: the command starts a mirror, so --domain defaults to a private one.
    `listen`: offer --zenoh-listen (not for a read-only observer, which never listens).
    `zenoh_mode`: offer --zenoh-mode (g1run derives it: client towards a robot's bridge, else peer).
    """
    g = p.add_argument_group("wire")
    g.add_argument("--transport", choices=TRANSPORTS, default="dds", help="dds (the robot's own) or zenoh")
    add_dds_options(
        g, own_mirror=own_mirror, iface_default=iface_default, domain_help=domain_help, iface_help=iface_help
    )
    g.add_argument(
        "--zenoh-connect",
        action="append",
        default=[],
        metavar="EP",
        help="zenoh endpoint to connect to, repeatable (default: tcp/127.0.0.1:7447 for a controller)",
    )
    if listen:
        g.add_argument(
            "--zenoh-listen",
            action="append",
            default=[],
            metavar="EP",
            help="zenoh endpoint to listen on, repeatable (default: tcp/127.0.0.1:7447 for the mirror, none otherwise)",
        )
    if zenoh_mode:
        g.add_argument("--zenoh-mode", choices=("peer", "client"), default="peer", help="zenoh session mode")


def add_dds_options(
    g: argparse._ActionsContainer,
    *,
    own_mirror: bool = False,
    iface_default: str | None = DEFAULT_IFACE,
    domain_help: str | None = None,
    iface_help: str | None = None,
) -> None:
    """--iface and --domain alone (a command that runs over both transports, e.g. g1bench)."""
    g.add_argument(
        "--iface",
        default=iface_default,
        metavar="IFACE",
        help=iface_help or f"DDS network interface (default {DEFAULT_IFACE}; the robot: its NIC on 192.168.123.x)",
    )
    g.add_argument(
        "--domain",
        type=number(lo=0, hi=232, integer=True),
        default=None if own_mirror else SIM_DOMAIN,
        metavar="N",
        help=domain_help
        or (
            f"DDS domain id (default: a private one in {PRIVATE_DOMAINS[0]}..{PRIVATE_DOMAINS[1]} for the "
            "mirror this command starts)"
            if own_mirror
            else f"DDS domain id (default {SIM_DOMAIN}, the simulators'; the robot: {ROBOT_DOMAIN})"
        ),
    )


def wire_options(args: argparse.Namespace) -> WireOptions:
    return WireOptions(
        transport=args.transport,
        iface=args.iface,
        domain=args.domain,
        zenoh_connect=tuple(args.zenoh_connect),
        zenoh_listen=tuple(getattr(args, "zenoh_listen", ())),
        zenoh_mode=getattr(args, "zenoh_mode", "peer"),
    )


def add_verbose(p: argparse.ArgumentParser) -> None:
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")


def add_joint_friction(p: argparse.ArgumentParser, what: str) -> None:
    """`--joint-friction NM` (g1sim, g1eval): Coulomb friction on every robot joint, for the drives'
    gear friction the trained model has none of."""
    p.add_argument(
        "--joint-friction",
        type=number(lo=0.0, hi=5.0, unit="N·m"),
        default=0.0,
        metavar="NM",
        help=f"Coulomb friction on every robot joint{what} (default 0: the mirror's own model; "
        "unitree_mujoco's G1 has 0.2)",
    )


# ------------------------------------------------------------------------------------- logging
def configure_logging(verbose: bool = False, *, quiet: bool = False) -> None:
    """The one log format; INFO (WARNING if `quiet`, DEBUG if `verbose`) to stderr."""
    level = logging.DEBUG if verbose else logging.WARNING if quiet else logging.INFO
    logging.basicConfig(level=level, format=LOG_FORMAT, datefmt=LOG_DATEFMT, stream=sys.stderr, force=True)


# ------------------------------------------------------------------------------------ progress
class Progress:
    """`advance()` after each item; a live bar on a terminal, nothing until `close()` otherwise."""

    def __init__(self, total: int, label: str, *, unit: str = "items", stream: TextIO | None = None):
        self.total, self.label, self.unit, self.done = total, label, unit, 0
        self._stream = sys.stderr if stream is None else stream
        self._t0 = time.perf_counter()
        self._bar: RichProgress | None = None
        self._task: TaskID | None = None
        if getattr(self._stream, "isatty", lambda: False)():
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, TimeElapsedColumn
            from rich.progress import Progress as RichProgress

            self._bar = RichProgress(
                "[bold]{task.description}",
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                console=Console(file=self._stream),
                transient=False,
            )
            self._bar.start()
            self._task = self._bar.add_task(label, total=total)

    def advance(self, n: int = 1) -> None:
        self.done += n
        if self._bar is not None and self._task is not None:
            self._bar.update(self._task, completed=self.done)

    def close(self) -> str:
        """Stop the bar; return (and, without a terminal, write) the one-line summary."""
        dt = time.perf_counter() - self._t0
        line = f"{self.label}: {self.done}/{self.total} {self.unit} in {dt:.1f} s ({self.done / max(dt, 1e-9):.2f}/s)"
        if self._bar is not None:
            self._bar.stop()
        else:
            self._stream.write(line + "\n")
            self._stream.flush()
        return line


@contextmanager
def progress(total: int, label: str, *, unit: str = "items") -> Iterator[Progress]:
    bar = Progress(total, label, unit=unit)
    try:
        yield bar
    finally:
        bar.close()
