"""g1eval on Ray: the same rollouts as the process pool, on loopback only, and nothing left behind.

Real Ray, on this machine: a head the module starts on 127.0.0.1, which a driver subprocess joins
(the `--ray ADDRESS` path), and the local Ray `g1eval --ray` starts itself (watched by PID from
/proc: which sockets its processes listen on, and that every one of them is gone after it). Ray
runs only in subprocesses: imported, it puts its vendored colorama and psutil on sys.path, which
test_lock would rightly see as not in the lock. Rollouts are short (0.5 s command segments) where
the test builds the specs itself.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import os
import pickle
import secrets
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from g1runtime.cli import eval as eval_cli
from g1runtime.eval import protocols
from g1runtime.eval.ray_backend import CONFINED_ENV, LOCAL, is_loopback
from g1runtime.eval.runner import run_all
from g1runtime.policy import DEFAULT_POLICY
from g1runtime.system.process import spawn, stop_process
from tests.support.loopback import free_port
from tests.support.process_tree import alive, cmdline, cpu_s, descendants, kill_all, wait_gone

ROOT = Path(__file__).resolve().parent.parent
PY = sys.executable
ENV = dict(os.environ, PYTHONPATH=str(ROOT))
needs_ray = pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="the 'ray' extra is not installed")


def _specs(seed: int = 5) -> list:
    """Two nominal rollouts and two under the paper's conditions (randomized chair), 1 s each."""
    lim = np.array([0.5, 0.5, 0.5])
    nominal = protocols.random_command(str(DEFAULT_POLICY), None, n=2, lower=-lim, upper=lim, seed=seed, segment_s=0.5)
    paper = protocols.random_command(
        str(DEFAULT_POLICY),
        None,
        n=2,
        lower=-lim,
        upper=lim,
        seed=seed + 1,
        segment_s=0.5,
        conditions="paper",
        randomize_chair=True,
    )
    return nominal + [dataclasses.replace(s, label=f"paper/{k}") for k, s in enumerate(paper)]


@pytest.fixture(scope="module")
def cluster_token(tmp_path_factory) -> dict[str, str]:
    """The environment that authenticates with the test head: a token made for this session only.

    Ray 2.61 requires token authentication on every cluster (RAY_AUTH_MODE=token is its default; Ray's
    docs: "Token authentication", and a `ray start --head` with no token PANICs). A head started by
    `ray start` does not make one: Ray's documented way is a token generated before the start, given to
    the head and to every driver — here by RAY_AUTH_TOKEN_PATH, a file in this session's temporary
    directory (never ~/.ray/auth_token, which would outlive the run and let a later run pass on it).
    Turning authentication off would test a configuration users should not run, so it stays on.
    """
    path = tmp_path_factory.mktemp("ray-auth") / "token"
    path.write_text(secrets.token_hex(32))
    path.chmod(0o600)
    return {"RAY_AUTH_TOKEN_PATH": str(path)}


@pytest.fixture(scope="module")
def head(cluster_token):
    """`ray start --head` on 127.0.0.1 (its own process group); stopped by signalling that group only."""
    port = free_port()
    env = dict(ENV, **CONFINED_ENV, **cluster_token, RAY_GRACEFUL_SHUTDOWN_DRAIN_TIMEOUT_S="0")
    proc = spawn(
        [
            str(Path(PY).parent / "ray"),
            "start",
            "--head",
            "--block",
            "--node-ip-address",
            "127.0.0.1",
            "--port",
            str(port),
            "--include-dashboard=false",
            "--num-cpus",
            "2",
            "--disable-usage-stats",
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    kids: list[int] = []
    try:
        log = []
        for line in proc.stdout:  # until the head says it is up (raylet registered), or it exits
            log.append(line)
            if "Ray runtime started" in line:
                break
        assert proc.poll() is None, "".join(log)
        threading.Thread(target=proc.stdout.read, daemon=True).start()
        yield f"127.0.0.1:{port}"
        kids = descendants(proc.pid)
    finally:
        stop_process(proc, timeout_s=15, sig=signal.SIGTERM)
        assert wait_gone(kids, 5.0) == [], [cmdline(k) for k in kids if alive(k)]
        kill_all(kids)


DRIVER = """
import dataclasses, pickle, sys
from g1runtime.eval.runner import run_all
from g1runtime.eval.ray_backend import RolloutFailed, ray_session
address, specs = pickle.load(sys.stdin.buffer)
broken = dataclasses.replace(specs[0], policy="/nonexistent/policy.onnx", label="random/broken")
with ray_session(address) as session:
    cpus = session.cpus
    results = run_all(specs, workers=None, label="ray", ray=session)
    capped = session.run(specs[:2], max_in_flight=1)
    try:
        session.run([specs[0], broken, specs[0]], max_in_flight=2)
        failure = None
    except RolloutFailed as exc:
        failure = str(exc)
pickle.dump((cpus, results, capped, failure), sys.stdout.buffer)
"""


@pytest.fixture(scope="module")
def on_the_head(head, cluster_token):
    """What a driver joining the head got: (its CPUs, the specs' results, 2 with one in flight, the
    message of a run with a broken rollout)."""
    run = subprocess.run(
        [PY, "-c", DRIVER],
        input=pickle.dumps((head, _specs())),
        capture_output=True,
        env=dict(ENV, **cluster_token),
        timeout=120,
    )
    assert run.returncode == 0, run.stderr.decode()
    return pickle.loads(run.stdout)


def _same(a, b) -> None:
    assert a.spec == b.spec and a.terminated == b.terminated and a.faults == b.faults
    assert (a.policy_start_s, a.robot_mass_kg, a.sim_s, a.dt_s) == (b.policy_start_s, b.robot_mass_kg, b.sim_s, b.dt_s)
    for f in dataclasses.fields(a.series):
        x, y = getattr(a.series, f.name), getattr(b.series, f.name)
        assert x.shape == y.shape and np.array_equal(x, y), f"{a.spec.label}: {f.name} differs"


@needs_ray
def test_rollouts_on_a_ray_cluster_are_the_pools_bit_for_bit(on_the_head):
    specs = _specs()
    pool = run_all(specs, workers=2, label="pool")
    cpus, on_ray, capped, _ = on_the_head
    assert cpus == 2
    assert [r.spec.label for r in on_ray] == [s.label for s in specs]
    assert len(pool[0].series) == 50 and len(pool[-1].series) == 50
    for a, b in zip(pool, on_ray):
        _same(a, b)
    for a, b in zip(pool, sorted(capped, key=lambda r: r.spec.label)):
        _same(a, b)


@needs_ray
def test_a_failed_rollout_fails_the_run_in_one_line_naming_it(on_the_head):
    assert on_the_head[3] == (
        "rollout 'random/broken' failed on Ray: PolicyError: policy file '/nonexistent/policy.onnx' does not exist"
    )


@needs_ray
def test_a_cluster_that_wants_a_token_we_lack_is_one_line_naming_the_fix_and_status_2(head, tmp_path):
    home = tmp_path / "home"  # a machine that never held a token: no ~/.ray, no RAY_AUTH_TOKEN*
    home.mkdir()
    env = {k: v for k, v in ENV.items() if not k.startswith("RAY_AUTH_TOKEN")}
    run = subprocess.run(
        [PY, "-m", "g1runtime.cli.eval", "--protocol", "checks", "--ray", head, "--out", str(tmp_path / "out")],
        capture_output=True,
        text=True,
        env=dict(env, HOME=str(home)),
        timeout=120,
    )
    assert run.returncode == 2, run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and f"could not connect to Ray at '{head}'" in lines[0], lines
    assert "this machine has no token" in lines[0] and "ray get-auth-token" in lines[0]
    assert "RAY_AUTH_TOKEN_PATH" in lines[0] and "Evaluation at scale" in lines[0]
    assert not (tmp_path / "out" / "eval.json").exists()


def _listening(pids) -> set[tuple[str, int, str]]:
    """(address, port, process: gcs_server, raylet, ray::run_rollout…) for each listening TCP or bound
    UDP socket of `pids`."""
    out = set()
    for pid in pids:
        try:
            sockets = psutil.Process(pid).net_connections(kind="inet")
        except psutil.Error:
            continue
        for c in sockets:
            if c.status == psutil.CONN_LISTEN or (c.type == socket.SOCK_DGRAM and not c.raddr):
                out.add((c.laddr.ip, c.laddr.port, Path(cmdline(pid).split(" ")[0]).name))
    return out


def _g1eval(out: Path, *args: str, env: dict[str, str] = ENV) -> subprocess.Popen:
    return subprocess.Popen(
        [PY, "-m", "g1runtime.cli.eval", "--protocol", "random", "--out", str(out), *args],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


@needs_ray
def test_g1eval_ray_listens_on_loopback_only_reports_as_the_pool_and_leaves_nothing(tmp_path):
    home = tmp_path / "home"  # the local Ray's token lives in its processes' environment, not in ~/.ray
    home.mkdir()
    proc = _g1eval(tmp_path / "ray", "--n", "2", "--ray", "--workers", "2", env=dict(ENV, HOME=str(home)))
    seen: set[int] = set()
    sockets: set[tuple[str, int, str]] = set()
    try:
        while proc.poll() is None:
            tree = [proc.pid, *descendants(proc.pid)]
            seen.update(tree)
            sockets.update(_listening(tree))
            time.sleep(0.2)
        err = proc.stderr.read()
        assert proc.returncode == 0, err
        assert wait_gone(seen, 5.0) == [], [cmdline(p) for p in seen if alive(p)]
    finally:
        proc.kill()
        kill_all(seen)
    assert not (home / ".ray").exists()
    owners = {who for _, _, who in sockets}
    assert {"gcs_server", "raylet", "ray::run_rollout", "python"} <= owners, sockets  # python: g1eval, the driver
    assert [f"{ip}:{port} ({who})" for ip, port, who in sockets if not is_loopback(ip)] == []

    assert eval_cli.main(["--protocol", "random", "--n", "2", "--workers", "2", "--out", str(tmp_path / "pool")]) == 0
    ray, pool = (json.loads((tmp_path / d / "eval.json").read_text()) for d in ("ray", "pool"))
    assert ray["speed"]["backend"] == "ray local" and pool["speed"]["backend"] == "pool"
    assert ray["random_command"] == pool["random_command"] and ray["random_command"]["rollouts"] == 2


@needs_ray
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_g1eval_ray_stopped_or_killed_takes_its_ray_with_it(tmp_path, sig):
    proc = _g1eval(tmp_path, "--n", "16", "--ray")
    kids: list[int] = []
    try:
        deadline = time.monotonic() + 60
        while not [k for k in descendants(proc.pid) if "ray::run_rollout" in cmdline(k) and cpu_s(k) > 1.0]:
            assert time.monotonic() < deadline and proc.poll() is None, "no rollout running on Ray"
            time.sleep(0.1)
        kids = descendants(proc.pid)
        assert any("raylet" in cmdline(k) for k in kids) and any("ray::DashboardAgent" in cmdline(k) for k in kids)
        proc.send_signal(sig)
        assert proc.wait(timeout=30) == (130 if sig == signal.SIGTERM else -9)
        assert wait_gone(kids, 3.0) == [], [cmdline(k) for k in kids if alive(k)]
    finally:
        proc.kill()
        kill_all(kids)
    if sig == signal.SIGTERM:
        assert proc.stderr.read().strip().splitlines()[-1] == "g1eval: interrupted"


def test_without_ray_installed_it_is_one_line_and_status_2(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError, as where it is not installed
    assert eval_cli.main(["--protocol", "checks", "--ray", "--out", str(tmp_path)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "--ray needs the optional 'ray' package" in lines[0], lines
    assert "pip install 'g1runtime[ray]'" in lines[0] and "requirements.lock" in lines[0]


def test_ray_is_imported_only_when_asked_for():
    code = "import sys, g1runtime.cli.eval, g1runtime.eval.ray_backend; print('ray' in sys.modules)"
    run = subprocess.run([PY, "-c", code], capture_output=True, text=True, env=ENV, check=True)
    assert run.stdout.strip() == "False"


def test_workers_with_ray_caps_the_rollouts_in_flight():
    assert eval_cli.parse_args([]).workers == (os.cpu_count() or 1) and eval_cli.parse_args([]).ray is None
    assert eval_cli.parse_args(["--ray"]).workers is None and eval_cli.parse_args(["--ray"]).ray == LOCAL
    cfg = eval_cli.parse_args(["--ray", "10.0.0.5:6379", "--workers", "3"])
    assert (cfg.ray, cfg.workers) == ("10.0.0.5:6379", 3)


@pytest.mark.parametrize(
    "address, loopback",
    [
        ("127.0.0.1:6379", True),
        ("localhost:1", True),
        ("[::1]:6379", True),
        ("::ffff:127.0.0.1", True),
        ("ray://127.0.0.2:10001", True),
        ("10.0.0.5:6379", False),
        ("head.example:6379", False),
        ("auto", False),
    ],
)
def test_which_addresses_are_loopback(address, loopback):
    assert is_loopback(address) is loopback
