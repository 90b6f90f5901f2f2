"""`g1power log` over real DDS and zenoh on loopback: against the MuJoCo mirror, and a tiny peer."""

from __future__ import annotations

import io
import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from firmware_msgs.bms import bms_fields_from
from firmware_msgs.codec import BMSSTATE
from g1runtime import power
from g1runtime.cli.power import LogConfig, run_log
from g1runtime.sim.battery import BatteryReading
from g1runtime.transport import Role, Topic, open_transport
from tests.support import ROOT
from tests.support.loopback import free_port, fresh_domain, wait_for

HEADER = "t_s,voltage_v,current_a,power_w,soc_pct,pack_temp_c,label"


def header_of(path: Path) -> str:
    return next(line for line in path.read_text().splitlines() if line and not line.startswith("#"))


def known_reading(current_a: float) -> BatteryReading:
    return BatteryReading(
        time_s=0.0,
        pack_voltage_v=47.123,
        open_circuit_voltage_v=47.4,
        current_a=current_a,
        power_w=47.123 * current_a,
        soc_percent=87.0,
        energy_used_wh=0.0,
        cell_voltages_v=(3.625,) * 13,
        pack_temperature_c=31.0,
        bms_temperature_c=34.0,
    )


class BmsPublisher:
    """A robot-side endpoint publishing BmsState_ at ~20 Hz from a thread (the codec's bytes)."""

    def __init__(self, wire, current_a: float = 2.5):
        rec = BMSSTATE.new()
        for name, value in bms_fields_from(known_reading(current_a)).items():
            rec[name] = value
        self.data = BMSSTATE.encode(rec)
        self.wire = wire
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        while not self.stop.wait(0.05):
            self.wire.publish(Topic.BMS, self.data)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join()


def test_log_writes_a_well_formed_csv_from_the_mirror_over_dds(tmp_path):
    domain = fresh_domain()
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    mirror = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "g1runtime.cli.sim",
            "--headless",
            "--iface",
            "lo",
            "--domain",
            str(domain),
            "--duration",
            "40",
            "--gamepad",
            "none",
        ],
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        err = io.StringIO()
        out = tmp_path / "seated.csv"
        status = run_log(
            LogConfig(
                output=out, label="seated", duration_s=1.5, iface="lo", domain=domain, first_sample_timeout_s=30.0
            ),
            stderr=err,
        )
    finally:
        mirror.terminate()
        mirror.wait(timeout=20)
    assert status == 0, err.getvalue()
    assert header_of(out) == HEADER
    text = out.read_text()
    assert text.startswith("# g1power log\n# label: seated\n") and "positive while discharging" in text
    assert text.rstrip().splitlines()[-1].startswith("# end: samples=")
    run = power.read_run(out)
    assert run.label == "seated" and run.n >= 5  # ~10 Hz for 1.5 s
    assert (run.t_s[0], bool((run.t_s[1:] > run.t_s[:-1]).all())) == (0.0, True)
    assert ((40.0 < run.voltage_v) & (run.voltage_v < 56.0)).all()
    assert (abs(run.power_w - run.voltage_v * run.current_a) < 0.01).all()
    # Motors disabled (nobody commands the mirror): the model's torque-free base load, ~99 W.
    assert 90.0 < run.power_w.mean() < 115.0 and (run.soc_pct > 0).all()
    assert "mean " in err.getvalue() and "gap" in err.getvalue()


def test_log_maps_a_known_bms_sample_to_volts_amps_watts_over_dds(tmp_path):
    domain = fresh_domain()
    out = tmp_path / "known.csv"
    with open_transport("dds", Role.ROBOT, iface="lo", domain=domain) as robot, BmsPublisher(robot):
        status = run_log(
            LogConfig(
                output=out, label="bench", duration_s=1.0, iface="lo", domain=domain, first_sample_timeout_s=15.0
            ),
            stderr=io.StringIO(),
        )
    assert status == 0
    run = power.read_run(out)
    assert run.n >= 5
    assert set(run.voltage_v) == {47.123} and set(run.current_a) == {2.5} and set(run.soc_pct) == {87.0}
    assert run.power_w == pytest.approx(47.123 * 2.5, abs=1e-3)


def test_log_over_zenoh_on_loopback(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    out = tmp_path / "z.csv"
    with open_transport("zenoh", Role.ROBOT, listen=[endpoint]) as robot, BmsPublisher(robot, current_a=1.25):
        status = run_log(
            LogConfig(
                output=out,
                label="z",
                duration_s=0.8,
                transport="zenoh",
                zenoh_connect=(endpoint,),
                first_sample_timeout_s=15.0,
            ),
            stderr=io.StringIO(),
        )
    assert status == 0
    run = power.read_run(out)
    assert run.n >= 3 and set(run.current_a) == {1.25}


def test_no_samples_is_a_clear_error_and_writes_nothing(tmp_path):
    err = io.StringIO()
    out = tmp_path / "none.csv"
    status = run_log(
        LogConfig(output=out, label="x", duration_s=1.0, iface="lo", domain=fresh_domain(), first_sample_timeout_s=0.5),
        stderr=err,
    )
    assert status == 1 and not out.exists()
    assert "g1power log: error: no BmsState_ on rt/lf/bmsstate within 0.5 s (dds iface=lo domain=" in err.getvalue()
    assert "check that the robot or the mirror runs and the --iface/--domain" in err.getvalue()


def test_a_bad_label_or_duration_is_refused_before_anything_opens(tmp_path):
    with pytest.raises(ValueError, match=r"--label 'a,b': expected a non-empty name without commas"):
        LogConfig(output=tmp_path / "x.csv", label="a,b")
    with pytest.raises(ValueError, match=r"--duration -1: expected a positive number of seconds"):
        LogConfig(output=tmp_path / "x.csv", label="x", duration_s=-1)


def test_two_sources_of_the_bms_state_are_refused_before_anything_is_written(tmp_path):
    domain, out, err = fresh_domain(), tmp_path / "two.csv", io.StringIO()
    with (
        open_transport("dds", Role.ROBOT, iface="lo", domain=domain) as robot,
        open_transport("dds", Role.ROBOT, iface="lo", domain=domain) as copy,
        BmsPublisher(robot),
        BmsPublisher(copy, current_a=9.0),
    ):
        status = run_log(
            LogConfig(output=out, label="x", duration_s=1.0, iface="lo", domain=domain, first_sample_timeout_s=15.0),
            stderr=err,
        )
    assert status == 2 and not out.exists(), err.getvalue()
    assert "more than one participant writes the robot's state (rt/lf/bmsstate: " in err.getvalue()
    assert "nothing was written" in err.getvalue()


def test_a_second_bms_source_mid_log_ends_the_file_there_and_says_so(tmp_path):
    domain, out, err = fresh_domain(), tmp_path / "mid.csv", io.StringIO()
    result: dict = {}
    with open_transport("dds", Role.ROBOT, iface="lo", domain=domain) as robot, BmsPublisher(robot):
        logging_thread = threading.Thread(
            target=lambda: result.setdefault(
                "status",
                run_log(
                    LogConfig(
                        output=out, label="x", duration_s=60.0, iface="lo", domain=domain, first_sample_timeout_s=15.0
                    ),
                    stderr=err,
                ),
            )
        )
        logging_thread.start()

        def rows() -> list[str]:
            return [ln for ln in out.read_text().splitlines() if ln and ln[0].isdigit()] if out.exists() else []

        wait_for(lambda: len(rows()) >= 5, 30.0, "the first samples in the file")
        with open_transport("dds", Role.ROBOT, iface="lo", domain=domain) as copy, BmsPublisher(copy, current_a=9.0):
            logging_thread.join(timeout=30)
    assert result["status"] == 1, err.getvalue()
    assert "ANOTHER SOURCE OF rt/lf/bmsstate" in err.getvalue() and "the file ends where it appeared" in err.getvalue()
    run = power.read_run(out)
    assert set(run.current_a) == {2.5}  # nothing of the copy's made it in
    assert "second_source" in out.read_text()
