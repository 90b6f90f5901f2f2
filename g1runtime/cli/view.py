"""`g1view`: open a saved telemetry file in Rerun, on loopback, with analytics off.

    g1view runs/today.rrd               # native viewer with a display, else the web viewer
    g1view runs/today.rrd --web         # http://127.0.0.1:PORT (ssh -L PORT:127.0.0.1:PORT from elsewhere)
    g1view runs/today.rrd --web --web-port 9090

The bundled viewer is started with a private config that opts out of analytics (the user's own
Rerun config is left alone) and, for the web viewer, `--bind 127.0.0.1`. The file's own layout
(telemetry/blueprint.py) is used. Runs until the window is closed or Ctrl-C.
Exit status: 0 after a normal end, 1 if the viewer failed, 2 for bad input.
"""

from __future__ import annotations

import logging
import shutil
import signal
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from g1runtime.commandline.options import EXIT_ERROR, EXIT_OK, CliParser, add_verbose, configure_logging, number

log = logging.getLogger("g1view")


@dataclass(frozen=True, kw_only=True)
class ViewConfig:
    """Which file, in which viewer."""

    path: Path
    """The .rrd file."""
    web: bool | None = None
    """True: the web viewer; False: the native one; None: native if a display exists."""
    web_port: int | None = None
    """Port of the web viewer's page (None: a free one)."""
    verbose: bool = False

    def __post_init__(self) -> None:
        if self.path.suffix != ".rrd":
            raise ValueError(f"{self.path}: expected a .rrd file (written by g1run --rerun save:PATH.rrd)")
        if not self.path.is_file():
            raise ValueError(f"{self.path}: no such file")


def parse_args(argv: list[str] | None = None) -> ViewConfig:
    p = CliParser("g1view", __doc__)
    p.add_argument("path", type=Path, help="a .rrd file")
    kind = p.add_mutually_exclusive_group()
    kind.add_argument("--web", action="store_true", help="the web viewer (default without a display)")
    kind.add_argument("--native", action="store_true", help="the native viewer (default with a display)")
    p.add_argument(
        "--web-port", type=number(lo=1024, hi=65535, integer=True), help="web viewer port (default: a free one)"
    )
    add_verbose(p)
    a = p.parse_args(argv)
    try:
        return ViewConfig(
            path=a.path, web=True if a.web else False if a.native else None, web_port=a.web_port, verbose=a.verbose
        )
    except ValueError as exc:
        p.error(str(exc))
        raise  # unreachable: p.error exits


def viewer_command(cfg: ViewConfig, *, web: bool, grpc_port: int, web_port: int) -> list[str]:
    """The bundled viewer's command line for `cfg` (loopback only)."""
    from g1runtime.telemetry.viewer import LOOPBACK, rerun_executable

    if web:
        return [
            rerun_executable(),
            "--serve-web",
            "--bind",
            LOOPBACK,
            "--port",
            str(grpc_port),
            "--web-viewer-port",
            str(web_port),
            str(cfg.path),
        ]
    return [rerun_executable(), "--bind", LOOPBACK, "--port", str(grpc_port), str(cfg.path)]


def run(cfg: ViewConfig) -> int:
    configure_logging(cfg.verbose)
    from g1runtime.telemetry.viewer import LOOPBACK, free_loopback_port, has_display, viewer_env, write_opt_out_config

    web = (not has_display()) if cfg.web is None else cfg.web
    workdir = Path(tempfile.mkdtemp(prefix="g1view-"))
    write_opt_out_config(workdir / "config")
    grpc_port, web_port = free_loopback_port(), cfg.web_port or free_loopback_port()
    cmd = viewer_command(cfg, web=web, grpc_port=grpc_port, web_port=web_port)
    try:
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, env=viewer_env(workdir / "config"))
        if web:
            log.info("web viewer: http://%s:%d (Ctrl-C to stop)", LOOPBACK, web_port)
        previous = signal.signal(signal.SIGTERM, lambda *_: proc.terminate())
        try:
            status = proc.wait()
        except KeyboardInterrupt:
            proc.terminate()
            status = proc.wait()
        finally:
            signal.signal(signal.SIGTERM, previous)
    except OSError as exc:
        log.error("the Rerun viewer could not start: %s", exc)
        return EXIT_ERROR
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    return EXIT_OK if status in (0, -signal.SIGTERM, 128 + signal.SIGTERM) else EXIT_ERROR


def main(argv: list[str] | None = None) -> int:
    return run(parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
