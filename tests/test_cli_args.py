"""Every command line behaves alike on bad input: exit status 2, one line naming the flag, no traceback."""

from __future__ import annotations

import importlib
import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _tool(path: str):
    name = f"tools_{Path(path).stem}"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, ROOT / path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module  # dataclasses look their module up while the file executes
        spec.loader.exec_module(module)
    return sys.modules[name]


CLIS = {
    # name: (how to load its main, the prog it reports, argv prefix)
    "g1run": (lambda: importlib.import_module("g1runtime.cli.run"), "g1run", []),
    "g1sim": (lambda: importlib.import_module("g1runtime.cli.sim"), "g1sim", []),
    "g1eval": (lambda: importlib.import_module("g1runtime.cli.eval"), "g1eval", []),
    "g1bench": (lambda: importlib.import_module("g1runtime.bench.suite"), "g1bench", []),
    "g1bench sim": (lambda: importlib.import_module("g1runtime.bench.suite"), "g1bench sim", ["sim"]),
    "g1power log": (lambda: importlib.import_module("g1runtime.cli.power"), "g1power log", ["log", "-o", "x.csv"]),
    "g1power compare": (
        lambda: importlib.import_module("g1runtime.cli.power"),
        "g1power compare",
        ["compare", "a", "b"],
    ),
    "g1replay": (lambda: importlib.import_module("g1runtime.cli.replay"), "g1replay", ["x.mcap"]),
    "g1train": (lambda: importlib.import_module("g1runtime.train.train"), "g1train", ["--run-dir", "r"]),
    "g1view": (lambda: importlib.import_module("g1runtime.cli.view"), "g1view", ["x.rrd"]),
    "g1demo": (lambda: importlib.import_module("g1runtime.cli.demo"), "g1demo", []),
    "power_dry_run": (lambda: _tool("tools/power_dry_run.py"), "power_dry_run.py", []),
}

BAD_VALUES = {
    # name: (argv, what the one line must name)
    "g1run": (["--send-rate-hz", "0"], "--send-rate-hz"),
    "g1sim": (["--duration", "-1"], "--duration"),
    "g1eval": (["--n", "0"], "--n"),
    "g1bench": (["--duration", "soon"], "--duration"),
    "g1bench sim": (["--steps", "many"], "--steps"),
    "g1power log": (["--duration", "0"], "--duration"),
    "g1power compare": (["--battery-wh", "-5"], "--battery-wh"),
    "g1replay": (["--policy"], "--policy"),
    "g1train": (["--iterations", "lots"], "--iterations"),
    "g1view": (["--web-port", "80"], "--web-port"),
    "g1demo": (["--policy"], "--policy"),
    "power_dry_run": (["--domain", "999"], "--domain"),
}

CASES = (
    [(name, ["--no-such-flag"], "--no-such-flag") for name in CLIS]
    + [(name, argv, flag) for name, (argv, flag) in BAD_VALUES.items()]
    + [
        ("g1run", ["--command", "0.1,0,0", "--command-schedule", "tour"], "--command-schedule"),
        ("g1run", ["--command-schedule", "3@0.3"], "--command-schedule"),
        ("g1run", ["--exit-lean", "0.5"], "--exit-lean"),
        ("g1run", ["--exit-lean", "-0.1"], "--exit-lean"),
    ]
)


@pytest.mark.parametrize("name, argv, names", CASES, ids=[f"{c[0]}:{' '.join(c[1])}" for c in CASES])
def test_bad_arguments_exit_2_with_one_line_naming_the_flag(name, argv, names, capsys):
    load, prog, prefix = CLIS[name]
    main = load().main
    with pytest.raises(SystemExit) as exit_info:
        main(prefix + argv)
    out, err = capsys.readouterr()
    assert exit_info.value.code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    # A subcommand's own errors name it (`g1power log: error:`); an unknown flag is the top parser's.
    who = lines[0].split(": error: ")[0]
    assert prog.startswith(who) and who.split()[0] == prog.split()[0], lines[0]
    assert names in lines[0] and f"(see {who} --help)" in lines[0]
    assert out == ""


@pytest.mark.parametrize("name", list(CLIS))
def test_help_shows_the_defaults(name, capsys):
    load, prog, prefix = CLIS[name]
    with pytest.raises(SystemExit) as exit_info:
        load().main(prefix[:1] + ["--help"] if prefix[:1] in (["log"], ["compare"], ["sim"]) else ["--help"])
    out, _ = capsys.readouterr()
    assert exit_info.value.code == 0 and "(default" in out, out


def test_the_console_entry_point_prints_no_traceback():
    """The same through a real process (what a user sees from the shell)."""
    proc = subprocess.run(
        [sys.executable, "-m", "g1runtime.cli.sim", "--domain", "x"], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines() == [
        "g1sim: error: argument --domain: 'x': expected an integer in [0, 232] (see g1sim --help)"
    ]


def test_g1run_exit_lean_reaches_the_loop():
    from g1runtime.cli.run import parse_args
    from g1runtime.runtime.settle import SettleConfig

    assert parse_args(["--backend", "mujoco"]).loop.settle.exit_lean_rad == SettleConfig().exit_lean_rad
    assert parse_args(["--backend", "mujoco", "--exit-lean", "0"]).loop.settle.exit_lean_rad == 0.0


def test_the_unitree_mujoco_profile_ramps_in_one_second_unless_told():
    from g1runtime.cli.run import parse_args

    peer = ["--backend", "real", "--iface", "lo", "--domain", "61", "--robot-profile", "unitree_mujoco"]
    assert parse_args(peer).loop.state_machine.ramp_s == 1.0
    assert parse_args([*peer, "--ramp-s", "2"]).loop.state_machine.ramp_s == 2.0
    assert parse_args(["--backend", "mujoco"]).loop.state_machine.ramp_s == 3.0
