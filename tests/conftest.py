"""Fixtures shared by the test modules (helpers live in tests/support/)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import tempfile

import mujoco
import pytest

from g1runtime.sim.model import SceneIndex, build_model
from tests.support.loopback import fresh_domain
from tests.support.vectors import VECTORS_DIR

SESSION_ENV = ("HOME", "TMPDIR", "XDG_CACHE_HOME", "XDG_CONFIG_HOME", "XDG_DATA_HOME", "XDG_STATE_HOME")
"""Where programs keep state. The suite points each at a directory of its own for the session (and its
children inherit it), so it needs nothing a home directory holds and leaves nothing in ~ or /tmp: a green
run must not depend on what an earlier run left (Ray's token once lived in ~/.ray and hid a failure)."""
_session_root: str | None = None


def pytest_configure(config):
    global _session_root
    _session_root = tempfile.mkdtemp(prefix="g1-suite-")
    for name in SESSION_ENV:
        path = os.path.join(_session_root, name.lower())
        os.makedirs(path)
        os.environ[name] = path
    tempfile.tempdir = None  # gettempdir() caches: read TMPDIR again


def pytest_unconfigure(config):
    if _session_root is not None:
        shutil.rmtree(_session_root, ignore_errors=True)


TEST_TIME_LIMIT_S = 300
"""No test here needs a minute; a blocked read on a child's pipe must fail the test, not the CI run."""


@pytest.fixture(autouse=True)
def _time_limit():
    """SIGALRM after TEST_TIME_LIMIT_S: the blocked call gets EINTR and the test fails with a message
    (the test thread is the main thread; child processes are ended by their tests' finally blocks)."""

    def expired(signum, frame):
        pytest.fail(f"the test ran longer than {TEST_TIME_LIMIT_S} s (a blocked read or wait?)", pytrace=True)

    previous = signal.signal(signal.SIGALRM, expired)
    signal.alarm(TEST_TIME_LIMIT_S)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


@pytest.fixture(scope="session")
def vector_index() -> list[dict]:
    return json.loads((VECTORS_DIR / "index.json").read_text())


@pytest.fixture
def domain() -> int:
    """A DDS domain id no other test of this session used (participants bind `lo`)."""
    return fresh_domain()


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    """The seated G1 + chair scene, built once per test module."""
    return build_model()


@pytest.fixture(scope="module")
def index(model) -> SceneIndex:
    return SceneIndex.from_model(model)
