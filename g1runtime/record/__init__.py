"""Recording a run to MCAP (`g1run --record`) and replaying it offline (`g1replay`).

    recorder = Recorder("run.mcap", session=SessionInfo(...))
    loop = ControlLoop(transport=recorder.wrap(transport), ..., hooks=(recorder.on_tick,))
    try:
        loop.run()
    finally:
        recorder.close()

    result = replay(read_recording("run.mcap"))      # bit-exact check with the recorded policy

schema.py says what a file holds, writer.py how it is written off the control thread,
reader.py how it is read back (also after kill -9), replay.py how it is re-run.
"""

from g1runtime.record.reader import Recording, RecordingError, read_recording
from g1runtime.record.replay import Mismatch, ReplayResult, replay
from g1runtime.record.schema import FORMAT_VERSION
from g1runtime.record.writer import Recorder, RecorderConfig, RecordError, RecordingTransport, SessionInfo

__all__ = [
    "FORMAT_VERSION",
    "Mismatch",
    "Recorder",
    "RecorderConfig",
    "RecordError",
    "Recording",
    "RecordingError",
    "RecordingTransport",
    "ReplayResult",
    "SessionInfo",
    "read_recording",
    "replay",
]
