"""Starting a Rerun viewer for live telemetry: loopback only, analytics off.

Why not `rr.spawn()` / `rr.serve_web_viewer()`: the viewer's gRPC server (and the web server)
bind `0.0.0.0` by default and the SDK helpers expose no bind address, so a telemetry viewer
would listen on every interface of a machine that sits on the robot's network. Instead this
module starts the viewer CLI itself with `--bind 127.0.0.1` and free loopback ports, waits until
it accepts connections, and the SDK connects outward to it (`connect_grpc`):

- a display (DISPLAY / WAYLAND_DISPLAY, or macOS/Windows): the native viewer, `rerun --bind
  127.0.0.1 --port P` (it closes when g1run ends, like every child of ours: see
  `g1runtime.system.process`; keep a run with `--rerun save:PATH.rrd`);
- none (SSH, headless box): `rerun --serve-web --bind 127.0.0.1 --port P --web-viewer-port W`, a
  web viewer at http://127.0.0.1:W (reach it with `ssh -L W:127.0.0.1:W`); stopped on close.

Analytics. Rerun 0.41 has no environment variable that turns analytics off (`FORCE_RERUN_ANALYTICS`
only turns them *on* in debug builds); the documented switch is `rerun analytics disable`, which
writes `analytics_enabled: false` into `analytics.json` in Rerun's config directory
($XDG_CONFIG_HOME/rerun on Linux). Analytics live in the viewer process, so each viewer we start
gets a private XDG_CONFIG_HOME holding exactly that file — opted out without touching the user's
own config. The logging SDK in this process (save / connect) has no analytics path.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
from collections.abc import Mapping
from pathlib import Path

from g1runtime.system.process import spawn, stop_process

log = logging.getLogger(__name__)

LOOPBACK = "127.0.0.1"


class ViewerError(RuntimeError):
    """The viewer could not be started or did not come up."""


def has_display(env: Mapping[str, str] | None = None, platform: str = sys.platform) -> bool:
    """Whether a native viewer window can open here (`env`: the environment, default os.environ)."""
    environ: Mapping[str, str] = os.environ if env is None else env
    if platform.startswith(("darwin", "win")):
        return True
    return bool(environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY"))


def rerun_executable() -> str:
    """The viewer binary shipped with rerun-sdk (`rerun_cli`), else `rerun` on PATH."""
    override = os.environ.get("RERUN_CLI_PATH")
    if override:
        return override
    try:
        import rerun_cli

        suffix = ".exe" if sys.platform.startswith("win") else ""
        candidate = Path(rerun_cli.__file__).resolve().parent / f"rerun{suffix}"
        if candidate.is_file():
            return str(candidate)
    except ImportError:
        pass
    found = shutil.which("rerun")
    if found is None:
        raise ViewerError("no Rerun viewer binary: install rerun-sdk (it ships rerun_cli) or put `rerun` on PATH")
    return found


def free_loopback_port() -> int:
    with socket.socket() as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


def write_opt_out_config(config_home: Path) -> Path:
    """`<config_home>/rerun/analytics.json` saying analytics are disabled; returns its path."""
    path = config_home / "rerun" / "analytics.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(
        json.dumps(
            {
                "analytics_enabled": False,
                "analytics_id": "g1runtime-opted-out",
                "metadata": {},
                "config_file_path": str(path),
                "data_dir_path": str(config_home / "rerun-analytics-data"),
            },
            indent=2,
        )
    )
    return path


def viewer_env(config_home: Path, base: dict[str, str] | None = None) -> dict[str, str]:
    """The environment for a viewer process: the caller's, with the opted-out config home."""
    env = dict(os.environ if base is None else base)
    env["XDG_CONFIG_HOME"] = str(config_home)
    return env


class ViewerProcess:
    """A viewer we started; `close()` stops it."""

    def __init__(self, *, process: subprocess.Popen, web: bool, grpc_port: int, web_port: int | None, workdir: Path):
        self.process = process
        self.web = web
        self.grpc_port = grpc_port
        self.web_port = web_port
        self.workdir = workdir
        self.grpc_url = f"rerun+http://{LOOPBACK}:{grpc_port}/proxy"
        """What the SDK connects to."""

    @property
    def url(self) -> str:
        """What a person opens: the web viewer's page, or the native viewer's gRPC address."""
        if self.web:
            return f"http://{LOOPBACK}:{self.web_port}/?url={urllib.parse.quote(self.grpc_url, safe='')}"
        return self.grpc_url

    def close(self) -> None:
        """Stop the viewer (web or native: no viewer outlives g1run) and remove its files."""
        stop_process(self.process, timeout_s=3.0, sig=signal.SIGTERM)
        shutil.rmtree(self.workdir, ignore_errors=True)


def _wait_listening(proc: subprocess.Popen, ports: list[int], timeout_s: float, log_path: Path) -> None:
    deadline = time.monotonic() + timeout_s
    pending = list(ports)
    while pending:
        if proc.poll() is not None:
            tail = log_path.read_text(errors="replace")[-2000:] if log_path.exists() else ""
            raise ViewerError(f"the Rerun viewer exited at start (status {proc.returncode}); its output:\n{tail}")
        try:
            with socket.create_connection((LOOPBACK, pending[0]), timeout=0.2):
                pending.pop(0)
                continue
        except OSError:
            pass
        if time.monotonic() > deadline:
            proc.kill()
            proc.wait()
            raise ViewerError(f"the Rerun viewer did not listen on {LOOPBACK}:{pending[0]} within {timeout_s:g} s")
        time.sleep(0.05)


def start_viewer(
    *, web: bool | None = None, startup_timeout_s: float = 20.0, memory_limit: str = "25%"
) -> ViewerProcess:
    """Start a viewer bound to 127.0.0.1 (native if a display exists and `web` is not True)."""
    web = (not has_display()) if web is None else web
    workdir = Path(tempfile.mkdtemp(prefix="g1runtime-rerun-"))
    write_opt_out_config(workdir / "config")
    grpc_port = free_loopback_port()
    cmd = [rerun_executable(), "--bind", LOOPBACK, "--port", str(grpc_port)]
    web_port = None
    if web:
        web_port = free_loopback_port()
        cmd += ["--serve-web", "--web-viewer-port", str(web_port), "--server-memory-limit", "512MiB"]
    else:
        cmd += ["--expect-data-soon", "--memory-limit", memory_limit]
    log_path = workdir / "viewer.log"
    with log_path.open("wb") as out:
        proc = spawn(
            cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT, env=viewer_env(workdir / "config")
        )
    try:
        _wait_listening(proc, [grpc_port] + ([web_port] if web_port else []), startup_timeout_s, log_path)
    except ViewerError:
        shutil.rmtree(workdir, ignore_errors=True)
        raise
    viewer = ViewerProcess(process=proc, web=web, grpc_port=grpc_port, web_port=web_port, workdir=workdir)
    log.info("Rerun %s viewer (pid %d) at %s", "web" if web else "native", proc.pid, viewer.url)
    return viewer
