"""g1power's library and `compare`: the paper's appendix numbers, CSV errors, gaps, BMS decoding."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest

from firmware_msgs.bms import bms_fields_from
from firmware_msgs.codec import BMSSTATE, TRUTH
from g1runtime import power
from g1runtime.cli.power import CompareConfig, run_compare
from g1runtime.sim.battery import Battery
from g1runtime.transport.base import Sample

PAPER_STANDING_W = 111.06
PAPER_SEATED_W = 101.25


def write_trial(path: Path, label: str, mean_w: float, n: int = 600, period_s: float = 0.1) -> Path:
    """A trial whose mean is exactly `mean_w` (±0.4 W alternating), written by the real writer."""
    samples = [
        power.PowerSample(
            t_s=k * period_s,
            voltage_v=46.8,
            current_a=(mean_w + 0.4 * (-1) ** k) / 46.8,
            power_w=mean_w + 0.4 * (-1) ** k,
            soc_pct=90.0,
            pack_temp_c=25.0,
        )
        for k in range(n)
    ]
    with path.open("w") as stream:
        writer = power.PowerCsvWriter(stream, label=label, metadata={"source": "test"})
        writer.write(samples)
        writer.finish({"samples": str(n)})
    return path


@pytest.fixture
def paper_trials(tmp_path):
    return (
        write_trial(tmp_path / "standing.csv", "standing", PAPER_STANDING_W),
        write_trial(tmp_path / "seated.csv", "seated", PAPER_SEATED_W),
    )


def test_compare_reproduces_the_papers_appendix(paper_trials):
    standing, seated = (power.read_run(p) for p in paper_trials)
    c = power.compare(standing, seated, battery_wh=421.2)
    assert c.first.label == "standing" and c.second.label == "seated"
    assert c.first.mean_w == pytest.approx(PAPER_STANDING_W, abs=1e-3)
    assert c.second.mean_w == pytest.approx(PAPER_SEATED_W, abs=1e-3)
    assert round(c.first.runtime_h, 2) == 3.79
    assert round(c.second.runtime_h, 2) == 4.16
    assert round(c.delta_runtime_min) == 22
    assert round(c.delta_w, 2) == -9.81
    assert c.first.n == c.second.n == 600 and c.first.gaps == ()


def test_compare_cli_prints_and_writes_the_exact_json_and_a_png(paper_trials, tmp_path):
    out, err = io.StringIO(), io.StringIO()
    cfg = CompareConfig(
        first=paper_trials[0], second=paper_trials[1], plot=tmp_path / "p.png", json_path=tmp_path / "p.json"
    )
    assert run_compare(cfg, stdout=out, stderr=err) == 0
    text = out.getvalue()
    assert "runtime 3.79 h" in text and "runtime 4.16 h" in text and "(+22 min;" in text and "-9.81 W" in text
    doc = json.loads((tmp_path / "p.json").read_text())
    assert set(doc) == {"runs", "delta_w", "delta_runtime_min", "battery_wh"}
    assert set(doc["runs"]) == {"standing", "seated"}
    for run in doc["runs"].values():
        assert set(run) == {"mean_w", "std_w", "runtime_h", "n"}
    assert doc["battery_wh"] == 421.2 and round(doc["delta_runtime_min"]) == 22
    assert doc["runs"]["seated"]["n"] == 600 and doc["runs"]["seated"]["std_w"] == pytest.approx(0.4, abs=1e-3)
    assert (tmp_path / "p.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_label_comes_from_the_file_then_the_metadata_then_the_name(tmp_path):
    plain = tmp_path / "morning_run.csv"
    plain.write_text("t_s,voltage_v,current_a,power_w,soc_pct\n0,46.8,2.0,93.6,90\n0.1,46.8,2.0,93.6,90\n")
    assert power.read_run(plain).label == "morning_run"
    meta = tmp_path / "x.csv"
    meta.write_text("# label: chair-A\nt_s,voltage_v,current_a,power_w,soc_pct\n0,46.8,2.0,93.6,90\n")
    assert power.read_run(meta).label == "chair-A"
    same_a = write_trial(tmp_path / "a.csv", "seated", 100.0, n=10)
    same_b = write_trial(tmp_path / "b.csv", "seated", 101.0, n=10)
    c = power.compare(power.read_run(same_a), power.read_run(same_b))
    assert set(c.as_json()["runs"]) == {"seated (a.csv)", "seated (b.csv)"}


def test_a_missing_column_names_it_and_the_expected_header(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("t_s,voltage_v,current_a,soc_pct\n0,46.8,2.0,90\n")
    with pytest.raises(
        power.PowerCsvError,
        match=r"'.*bad\.csv' lacks column\(s\) power_w; expected a header "
        r"with t_s,voltage_v,current_a,power_w,soc_pct "
        r"\(got: t_s,voltage_v,current_a,soc_pct\)",
    ):
        power.read_run(bad)


def test_an_empty_file_is_a_clear_error(tmp_path):
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    with pytest.raises(
        power.PowerCsvError,
        match=r"'.*empty\.csv' is empty; expected a g1power log CSV with "
        r"the header t_s,voltage_v,current_a,power_w,soc_pct",
    ):
        power.read_run(empty)
    only_comments = tmp_path / "comments.csv"
    only_comments.write_text("# g1power log\n# label: x\n")
    with pytest.raises(power.PowerCsvError, match=r"has no header line, only comments"):
        power.read_run(only_comments)


def test_zero_samples_is_a_clear_error(tmp_path):
    header_only = tmp_path / "none.csv"
    header_only.write_text("# g1power log\nt_s,voltage_v,current_a,power_w,soc_pct,pack_temp_c,label\n")
    with pytest.raises(power.PowerCsvError, match=r"'.*none\.csv' holds no samples \(a header, zero rows\)"):
        power.read_run(header_only)


def test_compare_cli_reports_csv_errors_with_status_1(tmp_path, paper_trials):
    (tmp_path / "empty.csv").write_text("\n")
    out, err = io.StringIO(), io.StringIO()
    assert run_compare(CompareConfig(first=paper_trials[0], second=tmp_path / "empty.csv"), stdout=out, stderr=err) == 1
    assert err.getvalue().startswith("g1power compare: error: '") and "is empty" in err.getvalue()
    assert run_compare(CompareConfig(first=tmp_path / "nope.csv", second=paper_trials[1]), stdout=out, stderr=err) == 1
    assert "nope.csv' does not exist; record one with `g1power log -o nope.csv`" in err.getvalue()


def test_malformed_values_name_the_line(tmp_path):
    bad = tmp_path / "v.csv"
    bad.write_text("t_s,voltage_v,current_a,power_w,soc_pct\n0,46.8,2.0,93.6,90\n0.1,46.8,2.0,abc,90\n")
    with pytest.raises(power.PowerCsvError, match=r"line 3: power_w='abc' is not a number"):
        power.read_run(bad)


def test_a_non_positive_mean_cannot_be_extrapolated_and_says_why():
    with pytest.raises(ValueError, match=r"positive \(discharging\) mean.*--discharge-sign -1"):
        power.runtime_h(421.2, -101.0)


def test_gaps_longer_than_three_median_periods_are_found():
    t = np.concatenate([np.arange(0, 1.05, 0.1), 1.6 + np.arange(0, 1.0, 0.1)])
    gaps, median = power.find_gaps(t)
    assert median == pytest.approx(0.1)
    assert len(gaps) == 1 and gaps[0].start_s == pytest.approx(1.0) and gaps[0].duration_s == pytest.approx(0.6)
    assert "1 gap(s) longer than 3× the median period 100.0 ms: 600 ms after t=1.00 s" in power.format_gaps(
        gaps, median
    )
    assert power.find_gaps(np.arange(0, 5, 0.1))[0] == ()


def _bms_bytes(battery_reading) -> bytes:
    rec = BMSSTATE.new()
    for name, value in bms_fields_from(battery_reading).items():
        rec[name] = value
    return BMSSTATE.encode(rec)


def test_bms_samples_decode_through_power_fields_with_discharge_positive():
    reading = Battery().reading()
    data = _bms_bytes(reading)
    s = power.sample_from_bms(data, t_s=0.5)
    assert s.voltage_v == pytest.approx(reading.pack_voltage_v, abs=1e-3)  # mV on the wire
    assert s.current_a == pytest.approx(reading.current_a, abs=1e-3)  # mA on the wire
    assert s.current_a > 0 and s.power_w == pytest.approx(s.voltage_v * s.current_a)
    assert s.soc_pct == round(reading.soc_percent) and s.t_s == 0.5
    flipped = power.sample_from_bms(data, t_s=0.5, discharge_sign=-1)
    assert flipped.current_a == -s.current_a and flipped.power_w == -s.power_w


def test_recording_on_the_simulated_clock_keeps_exactly_the_window():
    """A lockstep mirror runs faster than real time: the trial is cut by sim/truth time."""
    recorder = power.BmsRecorder(time_source="sim")
    bms = _bms_bytes(Battery().reading())
    truth = TRUTH.new()
    recorder.on_sample(Sample(data=bms, t_recv_ns=1, seq=1))  # before any truth: no clock yet
    assert recorder.skipped_no_clock == 1
    for k in range(31):  # 0.0 .. 3.0 s of simulated time at 10 Hz, all already received
        truth["time_s"] = 7.0 + 0.1 * k
        recorder.on_truth(Sample(data=TRUTH.encode(truth), t_recv_ns=k, seq=k + 1))
        recorder.on_sample(Sample(data=bms, t_recv_ns=k, seq=k + 2))
    stream = io.StringIO()
    writer = power.PowerCsvWriter(stream, label="seated")
    result = power.record_trial(recorder, writer, first=recorder.get(0.0), duration_s=2.0)
    assert not result.stalled and not result.interrupted
    assert len(result.samples) == 21 and result.samples[0].t_s == 0.0
    assert result.samples[-1].t_s == pytest.approx(2.0)
    run = power.parse_run(stream.getvalue(), path=Path("mem.csv"))
    assert run.n == 21 and run.label == "seated"
