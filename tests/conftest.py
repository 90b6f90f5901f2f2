"""Fixtures shared by the test modules (helpers live in tests/support/)."""

from __future__ import annotations

import json
import signal

import mujoco
import pytest

from g1runtime.sim.model import SceneIndex, build_model
from tests.support.loopback import fresh_domain
from tests.support.vectors import VECTORS_DIR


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
