"""The lock is the install: it agrees with pyproject.toml, and this environment is exactly it."""

from __future__ import annotations

import importlib.metadata as md
import tomllib

import pytest
from packaging.markers import default_environment
from packaging.requirements import Requirement

from tools import lockfile

EXEMPT = {"pip", "g1runtime"}
"""pip comes with the venv; the project is installed editable from the work tree."""


@pytest.fixture(scope="module")
def lock() -> lockfile.Lock:
    return lockfile.load()


def _declared() -> list[Requirement]:
    project = tomllib.loads(lockfile.PYPROJECT.read_text())["project"]
    reqs = list(project["dependencies"])
    for extra in lockfile.LOCKED_EXTRAS:
        reqs += project["optional-dependencies"][extra]
    return [Requirement(r) for r in reqs]


def test_lock_was_resolved_from_this_pyproject(lock):
    assert lock.pyproject == lockfile.pyproject_digest(), (
        "pyproject.toml's dependencies changed since requirements.lock was made: run `python3 tools/dev.py lock`"
    )


def test_every_declared_requirement_is_locked_within_its_range(lock):
    pins = lock.by_name()
    env = default_environment()
    for req in _declared():
        if req.marker is not None and not req.marker.evaluate(env):
            continue
        pin = pins.get(lockfile.normalize(req.name))
        assert pin is not None, f"{req} is declared in pyproject.toml but not locked"
        assert req.specifier.contains(pin.version, prereleases=True), f"locked {pin.line()} is outside {req}"


def test_pins_held_fixed_are_the_locked_versions(lock):
    pins = lock.by_name()
    for fixed in lockfile.PINS:
        req = Requirement(fixed)
        assert req.specifier.contains(pins[lockfile.normalize(req.name)].version)


def test_installed_environment_equals_the_lock(lock):
    installed = {lockfile.normalize(d.metadata["Name"]): d.version for d in md.distributions()}
    for name in EXEMPT:
        installed.pop(name, None)
    locked = {p.key: p.version for p in lock.pins}
    missing = {k: v for k, v in locked.items() if installed.get(k) != v}
    extra = {k: v for k, v in installed.items() if k not in locked}
    assert not missing and not extra, (
        f"environment differs from requirements.lock: not as locked {missing}, not in the lock {extra}; "
        "rebuild with `rm -r .venv && python3 tools/dev.py setup`"
    )


def test_lock_is_for_this_interpreter(lock):
    assert lock.target == lockfile.target()


def test_parse_round_trip_and_errors(lock):
    assert lockfile.parse(lock.render()) == lock
    with pytest.raises(lockfile.LockError, match="expected 'name==version"):
        lockfile.parse("# target: x\n# pyproject: sha256:y\n[runtime]\nnumpy>=1\n")
    with pytest.raises(lockfile.LockError, match="target"):
        lockfile.parse("[runtime]\n")
    with pytest.raises(lockfile.LockError, match="unknown section"):
        lockfile.parse("# target: x\n# pyproject: sha256:y\n[extras]\n")
