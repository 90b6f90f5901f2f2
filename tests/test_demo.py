"""The quick start's demo: the shipped seated policy through the tour, end to end (g1run, the mirror
as a process, real CycloneDDS on loopback), and what it tells a newcomer."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from g1runtime.cli.demo import report


def test_the_demo_drives_the_tour_settles_and_says_what_happened(tmp_path):
    out = tmp_path / "demo"
    run = subprocess.run(
        [sys.executable, "-m", "g1runtime.cli.demo", "--out", str(out)], capture_output=True, text=True, timeout=240
    )
    assert run.returncode == 0, run.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["faults"] == [] and summary["final_state"] == "EXIT"
    legs = {tuple(leg["command"]): leg for leg in summary["sim"]["legs"]}
    for command, axis in (((0.4, 0.0, 0.0), 0), ((-0.4, 0.0, 0.0), 0), ((0.0, 0.0, 0.4), 2), ((0.0, 0.0, -0.4), 2)):
        mean = legs[command]["mean_twist"][axis]
        assert mean * command[axis] > 0 and abs(mean) > 0.2, (command, legs[command])  # it moves where it is told
    assert summary["sim"]["chair_path_m"] > 2.0 and summary["sim"]["pelvis_tilt_max_deg"] < 20.0
    (stop,) = summary["stops"]
    assert stop["kind"] == "settle" and stop["outcome"] == "at rest" and stop["reason"].startswith("command schedule")
    assert (out / "demo.rrd").stat().st_size > 100_000
    text = run.stdout
    for words in (
        "forward",
        "backward",
        "turn left",
        "The chair rolled",
        "settled at rest",
        "Faults: none.",
        f"Telemetry: {out / 'demo.rrd'}",
    ):
        assert words in text, words


def test_the_report_names_faults_and_cuts():
    summary = {
        "sim": {"legs": []},
        "faults": [{"kind": "tilt", "t": 3.25, "detail": "pelvis tilt 61° > 60°"}],
        "stops": [{"kind": "cut", "reason": "tilt: pelvis tilt 61°", "outcome": "damping", "settle_s": 0.0}],
    }
    text = report(summary, Path("runs/x"), Path("runs/x/p.onnx"))
    assert "Faults: tilt at 3.2 s (pelvis tilt 61° > 60°)" in text and "was cut to damping" in text
