"""A live viewer that falls back to the web viewer, at start and when it dies during a run.

The native viewer can fail in ways the SDK cannot see: without an X server it opens its gRPC port
and then exits; with software GL it starts and dies at its first frame (wgpu: `R32Float`). Before
this module, a run then logged only "flush incomplete" and its telemetry was lost. Now:

- `start_live_viewer` starts the native viewer (if there is a display and the spec did not say
  `live:web`), checks that it is still alive `native_grace_s` later, and otherwise says why and
  starts the loopback web viewer instead (`live:native` asked for native only: it fails instead);
- `LiveOutput`, before each send, checks that its viewer still runs; if not, it starts a web viewer,
  reconnects the stream, and the sink re-sends the static entities and the layout.
"""

from __future__ import annotations

import logging
import re
import time

import rerun as rr

from g1runtime.telemetry.columns import Output, Rows
from g1runtime.telemetry.viewer import ViewerError, ViewerProcess, has_display, start_viewer

log = logging.getLogger(__name__)


_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def _first_error_line(text: str) -> str:
    """The viewer's own reason: its last line naming an error or panic (colour codes removed)."""
    lines = [ln.strip() for ln in _ANSI.sub("", text).splitlines() if ln.strip()]
    for ln in reversed(lines):
        if "error" in ln.lower() or "panic" in ln.lower():
            return ln[-300:]
    return lines[-1][-300:] if lines else "no output"


def _alive_after(viewer: ViewerProcess, grace_s: float) -> bool:
    deadline = time.monotonic() + grace_s
    while time.monotonic() < deadline:
        if viewer.process.poll() is not None:
            return False
        time.sleep(0.05)
    return viewer.process.poll() is None


def viewer_output(viewer: ViewerProcess) -> str:
    """What the viewer printed so far (its log file), for error messages."""
    path = viewer.workdir / "viewer.log"
    try:
        return path.read_text(errors="replace")[-4000:]
    except OSError:
        return ""


def start_live_viewer(
    *, web: bool | None = None, native_grace_s: float = 1.5, env_display: bool | None = None
) -> ViewerProcess:
    """A running loopback viewer: native where it can run, else the web viewer (said in the log).

    `web`: True forces the web viewer, False the native one (no fallback: ViewerError), None decides.
    """
    display = has_display() if env_display is None else env_display
    if web or (web is None and not display):
        return start_viewer(web=True)
    try:
        viewer = start_viewer(web=False)
    except ViewerError as exc:
        reason = _first_error_line(str(exc))
        if web is False:
            raise ViewerError(
                f"the native Rerun viewer could not start: {reason}; "
                "use --rerun live:web (or live, which falls back by itself)"
            ) from exc
    else:
        if _alive_after(viewer, native_grace_s):
            return viewer
        reason = f"it exited at start (status {viewer.process.returncode}): {_first_error_line(viewer_output(viewer))}"
        viewer.close()
        if web is False:
            raise ViewerError(
                f"the native Rerun viewer could not start: {reason}; "
                "use --rerun live:web (or live, which falls back by itself)"
            )
    log.warning("the native Rerun viewer could not start (%s); falling back to the web viewer", reason)
    fallback = start_viewer(web=True)
    log.warning("Rerun web viewer instead: open %s", fallback.url)
    return fallback


class LiveOutput(Output):
    """An Output connected to a viewer we started; replaced by a web viewer if that one dies."""

    def __init__(
        self, recording: rr.RecordingStream, viewer: ViewerProcess, *, blueprint: rr.blueprint.Blueprint | None = None
    ):
        super().__init__(recording, chunk_s=0.0)
        self.viewer = viewer
        self.blueprint = blueprint
        self.replacements = 0
        self.failed = False
        """No viewer could be started after the first died: rows are dropped from now on."""
        self._connect()

    def _connect(self) -> None:
        self.recording.connect_grpc(self.viewer.grpc_url)
        if self.blueprint is not None:
            self.recording.send_blueprint(self.blueprint, make_active=True, make_default=True)

    def ensure_connected(self) -> bool:
        """True when the viewer had died and a new (web) viewer was connected: re-send the static data."""
        if self.failed or self.viewer.process.poll() is None:
            return False
        reason = _first_error_line(viewer_output(self.viewer))
        status = self.viewer.process.returncode
        self.viewer.close()
        self._pending.clear()
        self._since = None
        try:
            self.viewer = start_viewer(web=True)
        except ViewerError as exc:
            self.failed = True
            log.error(
                "the Rerun viewer exited (status %s: %s) and no web viewer could start: %s; live telemetry "
                "stops here (the run goes on)",
                status,
                reason,
                exc,
            )
            return False
        self.replacements += 1
        log.warning(
            "the Rerun viewer exited during the run (status %s: %s); telemetry continues in the web "
            "viewer at %s (what was shown before is lost there; keep runs with live+save:PATH.rrd)",
            status,
            reason,
            self.viewer.url,
        )
        self._connect()
        return True

    def add(self, rows: list[Rows]) -> None:
        if not self.failed:
            super().add(rows)
