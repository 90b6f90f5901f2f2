"""The lock file: every distribution the bootstrap installs, pinned by version and sha256.

Standard library only: `tools/dev.py` imports it before any virtual environment exists.

The lock is resolved by pip itself (`pip install --dry-run --report`) on the target it names in its
header, so it holds the exact file each package installs there. `requirements.lock` looks like::

    # target: cp311-linux-x86_64
    # pyproject: sha256:<digest of pyproject's dependency lists>
    [build]
    setuptools==84.2.1 --hash=sha256:...
    [runtime]
    numpy==2.4.6 --hash=sha256:...

Two sections, because cyclonedds (no wheel for CPython >= 3.11) and the project itself are built
without build isolation from the locked setuptools, so nothing is resolved at install time: the
bootstrap installs [build] first, then [runtime], handing pip one plain requirements file per
section (`Lock.section_text`; pip would not accept the `[...]` lines).
"""

from __future__ import annotations

import hashlib
import json
import platform
import re
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
LOCK_PATH = ROOT / "requirements.lock"
PYPROJECT = ROOT / "pyproject.toml"
LOCKED_EXTRAS = ("dev", "train", "ray")
BUILD_PACKAGES = ("setuptools", "wheel")
"""Installed first; cyclonedds' sdist and the project build with them (no build isolation)."""

PINS = ("cyclonedds==0.10.2", "torch==2.13.0")
"""Held fixed when the lock is refreshed: cyclonedds 0.10.2 matches Debian's 0.10.2 C library the
robot's stack speaks; torch 2.13.0 is the CPU build these machines keep on disk (a newer torch
resolves to a several-GB CUDA build)."""


class LockError(RuntimeError):
    pass


@dataclass(frozen=True)
class Pin:
    name: str
    version: str
    sha256: str
    section: str

    @property
    def key(self) -> str:
        return normalize(self.name)

    def line(self) -> str:
        return f"{self.name}=={self.version} --hash=sha256:{self.sha256}"


def normalize(name: str) -> str:
    """PEP 503 name: `Jinja2`, `jinja2` and `jinja_2` compare equal."""
    return re.sub(r"[-_.]+", "-", name).lower()


def target() -> str:
    """The interpreter and platform a lock is valid for, e.g. `cp311-linux-x86_64`."""
    impl = sys.implementation.name[:2] if sys.implementation.name == "cpython" else sys.implementation.name
    return f"{impl}{sys.version_info.major}{sys.version_info.minor}-{sys.platform}-{platform.machine().lower()}"


def pyproject_digest(pyproject: Path = PYPROJECT) -> str:
    """sha256 over the dependency lists the lock was resolved from (dependencies + locked extras)."""
    project = _toml(pyproject)["project"]
    extras = project.get("optional-dependencies", {})
    payload = {
        "dependencies": sorted(project.get("dependencies", [])),
        **{e: sorted(extras.get(e, [])) for e in LOCKED_EXTRAS},
        "pins": list(PINS),
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def _toml(path: Path) -> dict:
    import tomllib  # Python >= 3.11, which the lock targets

    return tomllib.loads(path.read_text())


@dataclass(frozen=True)
class Lock:
    target: str
    pyproject: str
    pins: tuple[Pin, ...]

    def section_text(self, section: str) -> str:
        return "".join(p.line() + "\n" for p in self.pins if p.section == section)

    def by_name(self) -> dict[str, Pin]:
        return {p.key: p for p in self.pins}

    def render(self) -> str:
        head = [
            "# g1runtime lock: every distribution tools/dev.py installs, by exact version and sha256.",
            "# Made by pip's own resolver; refresh with `python3 tools/dev.py lock` (README: Install).",
            f"# target: {self.target}",
            f"# pyproject: sha256:{self.pyproject}",
        ]
        body: list[str] = []
        for section in ("build", "runtime"):
            body.append(f"[{section}]")
            body.extend(p.line() for p in sorted(self.pins, key=lambda p: p.key) if p.section == section)
        return "\n".join(head + body) + "\n"


def parse(text: str, origin: str = "requirements.lock") -> Lock:
    fields: dict[str, str] = {}
    pins: list[Pin] = []
    section = ""
    for number, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            m = re.match(r"#\s*(target|pyproject):\s*(\S+)", line)
            if m:
                fields[m.group(1)] = m.group(2).removeprefix("sha256:")
            continue
        if line.startswith("["):
            section = line.strip("[]")
            if section not in ("build", "runtime"):
                raise LockError(f"{origin}:{number}: unknown section [{section}]")
            continue
        m = re.fullmatch(r"([A-Za-z0-9][A-Za-z0-9._-]*)==(\S+)\s+--hash=sha256:([0-9a-f]{64})", line)
        if m is None or not section:
            raise LockError(
                f"{origin}:{number}: expected 'name==version --hash=sha256:<64 hex>' in a section, got {raw!r}"
            )
        pins.append(Pin(m.group(1), m.group(2), m.group(3), section))
    for key in ("target", "pyproject"):
        if key not in fields:
            raise LockError(f"{origin}: header line '# {key}: …' is missing; refresh with `python3 tools/dev.py lock`")
    return Lock(fields["target"], fields["pyproject"], tuple(pins))


def load(path: Path = LOCK_PATH) -> Lock:
    if not path.is_file():
        raise LockError(f"{path} is missing; make it with `python3 tools/dev.py lock`")
    return parse(path.read_text(), origin=path.name)


def from_pip_report(report: dict, *, target_name: str, digest: str, project: str = "g1runtime") -> Lock:
    """Turn `pip install --dry-run --report` output into a Lock (the project itself left out)."""
    pins = []
    for item in report["install"]:
        name = item["metadata"]["name"]
        if normalize(name) == normalize(project):
            continue
        hashes = item["download_info"].get("archive_info", {}).get("hashes", {})
        if "sha256" not in hashes:
            raise LockError(f"pip reported no sha256 for {name} ({item['download_info'].get('url')})")
        section = "build" if normalize(name) in BUILD_PACKAGES else "runtime"
        pins.append(Pin(name, item["metadata"]["version"], hashes["sha256"], section))
    return Lock(target_name, digest, tuple(pins))
