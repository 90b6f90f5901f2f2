"""Fixtures shared by the test modules (helpers live in tests/support/)."""

from __future__ import annotations

import json

import mujoco
import pytest

from g1runtime.sim.model import SceneIndex, build_model
from tests.support.loopback import fresh_domain
from tests.support.vectors import VECTORS_DIR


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
