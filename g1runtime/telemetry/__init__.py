"""Live telemetry of a run in Rerun (`g1run --rerun live|save:PATH.rrd|live+save:PATH.rrd|off`).

    telemetry = open_telemetry("live", monitor=monitor, sim_scene=True)
    loop = ControlLoop(..., hooks=(telemetry.submit,))
    try:
        loop.run()
    finally:
        telemetry.close()

`submit` is the loop's hook: it only hands the `TickRecord` to a worker thread (it never blocks;
overflow is dropped and counted in `telemetry.dropped`). BMS power (and, from the mirror, its
ground truth) arrive through listeners on `monitor`, any transport endpoint that subscribes to
rt/lf/bmsstate (the controller's own on the real robot; the mirror's monitor also carries
sim/truth, needed for the measured velocity and the 3D scene). See pipeline.py for the threading,
rerun_sink.py for what is logged, columns.py for how it becomes few chunks, blueprint.py for the
layout, viewer.py for the loopback-only viewer, live.py for the web fallback, scene.py for the 3D view.
"""

from __future__ import annotations

import logging
import uuid
from dataclasses import dataclass
from pathlib import Path

from g1runtime.telemetry.pipeline import Batch, Telemetry, TelemetryConfig, TelemetrySink
from g1runtime.transport.base import SUBSCRIBES, Topic, Transport

log = logging.getLogger(__name__)

MODES = ("live", "save", "live+save", "off")
APPLICATION_ID = "g1runtime"
SPEC_HELP = "live, live:web, live:native, save:PATH.rrd, live+save:PATH.rrd or off"
FILE_CHUNK_S = 30.0
"""A file gets each entity's rows in one chunk per this many seconds (columns.py)."""


class TelemetryError(RuntimeError):
    """Telemetry could not be set up (bad spec, viewer did not start, file not writable)."""


@dataclass(frozen=True, kw_only=True)
class TelemetrySpec:
    """A parsed `--rerun` value."""

    mode: str
    """"live", "save", "live+save" or "off"."""
    path: Path | None = None
    """The .rrd file ("save", "live+save")."""
    web: bool | None = None
    """"live": force the web viewer (True) or the native one (False); None decides by display,
    falling back to the web viewer when the native one cannot start."""

    @property
    def live(self) -> bool:
        return self.mode in ("live", "live+save")


def parse_spec(spec: str) -> TelemetrySpec:
    """One of SPEC_HELP; ValueError otherwise."""
    text = (spec or "").strip()
    mode, sep, arg = text.partition(":")
    if mode == "off" and not sep:
        return TelemetrySpec(mode="off")
    if mode == "live":
        if not sep:
            return TelemetrySpec(mode="live")
        if arg in ("web", "native"):
            return TelemetrySpec(mode="live", web=arg == "web")
    if mode in ("save", "live+save") and arg:
        path = Path(arg)
        if path.suffix != ".rrd":
            raise ValueError(f"telemetry spec {spec!r}: the file must end in .rrd, e.g. {mode}:runs/today.rrd")
        return TelemetrySpec(mode=mode, path=path)
    raise ValueError(f"telemetry spec {spec!r}: expected {SPEC_HELP}")


def open_telemetry(
    spec: str | TelemetrySpec,
    *,
    monitor: Transport | None = None,
    sim_scene: bool = False,
    config: TelemetryConfig = TelemetryConfig(),
    application_id: str = APPLICATION_ID,
    file_chunk_s: float = FILE_CHUNK_S,
) -> Telemetry:
    """A running Telemetry for `spec` (see the module docstring). Close it when the run ends.

    `monitor` is not owned (close it after the telemetry). `sim_scene` adds the 3D robot and
    chair; it needs sim/truth, so `monitor` must be a Role.MONITOR endpoint on the mirror's wire.
    Raises ValueError for a bad spec or combination, TelemetryError if the viewer/file fails.
    """
    parsed = parse_spec(spec) if isinstance(spec, str) else spec
    if parsed.mode == "off":
        return Telemetry(None, config=config, description="off")
    truth = monitor is not None and Topic.SIM_TRUTH in SUBSCRIBES[monitor.role]
    bms = monitor is not None and Topic.BMS in SUBSCRIBES[monitor.role]
    if sim_scene and not truth:
        raise ValueError(
            "sim_scene=True needs the mirror's sim/truth: pass monitor=backend.monitor() "
            "(a Role.MONITOR endpoint on the mirror's wire)"
        )

    import rerun as rr  # only a process that logs telemetry loads Rerun

    from g1runtime.telemetry.blueprint import build_blueprint
    from g1runtime.telemetry.columns import Output
    from g1runtime.telemetry.live import LiveOutput, start_live_viewer
    from g1runtime.telemetry.rerun_sink import RerunSink
    from g1runtime.telemetry.scene import SceneGeometry
    from g1runtime.telemetry.viewer import ViewerError

    recording_id = str(uuid.uuid4())
    blueprint = build_blueprint(sim_scene=sim_scene)
    outputs: list[Output] = []
    live = None
    parts = []
    try:
        if parsed.path is not None:
            # The file and the viewer are two streams of one recording: the file holds long chunks,
            # the viewer gets every batch, and a viewer that dies is replaced without touching the file.
            parsed.path.parent.mkdir(parents=True, exist_ok=True)
            saving = rr.RecordingStream(application_id, recording_id=recording_id)
            saving.save(parsed.path, default_blueprint=blueprint)
            outputs.append(Output(saving, chunk_s=file_chunk_s))
            parts.append(f"save:{parsed.path}")
        if parsed.live:
            viewer = start_live_viewer(web=parsed.web)
            live = LiveOutput(
                rr.RecordingStream(application_id, recording_id=recording_id), viewer, blueprint=blueprint
            )
            outputs.append(live)
            parts.insert(0, f"live ({'web' if viewer.web else 'native'}) {viewer.url}")
        scene = SceneGeometry() if sim_scene else None
        sink = RerunSink(outputs, scene=scene)
    except (OSError, ViewerError, RuntimeError) as exc:
        if live is not None:
            live.viewer.close()
        raise TelemetryError(f"telemetry {parsed.mode!r} could not start: {exc}") from exc
    description = " + ".join(parts)
    telemetry = Telemetry(sink, config=config, scene=scene, live=live, description=description)
    if monitor is not None:  # (bms and truth are False without one)
        if bms:
            monitor.add_listener(Topic.BMS, telemetry.on_bms)
        if truth:
            monitor.add_listener(Topic.SIM_TRUTH, telemetry.on_truth)
    log.info("telemetry: %s%s%s", description, ", BMS power" if bms else "", ", mirror truth" if truth else "")
    return telemetry


__all__ = [
    "Batch",
    "FILE_CHUNK_S",
    "MODES",
    "SPEC_HELP",
    "Telemetry",
    "TelemetryConfig",
    "TelemetryError",
    "TelemetrySink",
    "TelemetrySpec",
    "open_telemetry",
    "parse_spec",
]
