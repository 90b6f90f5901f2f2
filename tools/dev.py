#!/usr/bin/env python3
"""Set up the project on a fresh machine and run its main jobs: `python3 tools/dev.py demo|test|…`.

Needs only Python 3.11 (the interpreter the lock was made for). On first use it creates `.venv/`,
makes sure the CycloneDDS **0.10.x** C library is present (the robot's DDS; PyPI has no cyclonedds
0.10 wheel for CPython >= 3.11, so pip builds it against the C library), and installs exactly
`requirements.lock` (versions and sha256 hashes, `--require-hashes --no-deps`, no build isolation:
nothing is resolved at install time), then the project itself, editable. Later calls reuse the
environment until the lock changes. `python3 tools/dev.py lock` re-resolves the lock from
`pyproject.toml` (see tools/lockfile.py).

C library lookup, in order: `$CYCLONEDDS_HOME`; Debian/Ubuntu's `cyclonedds-dev` under /usr;
installing `cyclonedds-dev` with apt when running as root (or with passwordless sudo). Anything
else stops with the exact command to run. It never falls back to cyclonedds 11.x, which cannot
talk to the robot.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import lockfile  # noqa: E402  (a sibling module; tools/ is not a package)

ROOT = lockfile.ROOT
VENV = Path(os.environ.get("G1_VENV", ROOT / ".venv"))
REQUIRED_DDS = (0, 10)


class SetupError(RuntimeError):
    pass


def _log(msg: str) -> None:
    print(f"[dev] {msg}", file=sys.stderr, flush=True)


def _dds_version(prefix: Path) -> tuple[int, int, int] | None:
    header = prefix / "include" / "dds" / "version.h"
    if not header.is_file():
        return None
    text = header.read_text()
    parts = [re.search(rf"#define DDS_VERSION_{k} (\d+)", text) for k in ("MAJOR", "MINOR", "PATCH")]
    if not all(parts):
        return None
    return tuple(int(p.group(1)) for p in parts)  # type: ignore[union-attr]


def _system_libdir() -> Path | None:
    """Directory of the system's libddsc.so (Debian puts it under /usr/lib/<multiarch>)."""
    candidates = sorted(Path("/usr/lib").glob("*/libddsc.so")) + [Path("/usr/lib/libddsc.so")]
    for lib in candidates:
        if lib.exists():
            return lib.parent
    return None


def _apt_install_dds() -> None:
    apt = shutil.which("apt-get")
    if apt is None:
        raise SetupError(
            "the CycloneDDS 0.10.x C library is missing and there is no apt-get here. Build "
            "releases/0.10.x of https://github.com/eclipse-cyclonedds/cyclonedds, install it under a "
            "prefix, and run again with CYCLONEDDS_HOME=<prefix>."
        )
    sudo: list[str] = []
    if os.geteuid() != 0:
        if shutil.which("sudo") and subprocess.run(["sudo", "-n", "true"], capture_output=True).returncode == 0:
            sudo = ["sudo", "-n"]
        else:
            raise SetupError(
                "the CycloneDDS 0.10.x C library is missing. Install it with\n"
                "    sudo apt-get install -y cyclonedds-dev\n"
                "(Debian 12 / Ubuntu 24.04 ship 0.10.x) and run this again."
            )
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    _log("installing cyclonedds-dev with apt-get (CycloneDDS 0.10.x C library)")
    cmd = sudo + [apt, "install", "-y", "-q", "cyclonedds-dev"]
    if subprocess.run(cmd, env=env).returncode != 0:
        subprocess.run(sudo + [apt, "update", "-q"], env=env, check=True)
        subprocess.run(cmd, env=env, check=True)


def cyclonedds_home() -> Path:
    """A prefix with include/, lib/ and bin/ of a CycloneDDS 0.10.x C library."""
    given = os.environ.get("CYCLONEDDS_HOME")
    if given:
        prefix = Path(given).expanduser()
        version = _dds_version(prefix)
        if version is None:
            raise SetupError(f"CYCLONEDDS_HOME={given} has no include/dds/version.h")
        if version[:2] != REQUIRED_DDS:
            raise SetupError(f"CYCLONEDDS_HOME={given} is CycloneDDS {version}; the G1 needs 0.10.x")
        return prefix
    if _dds_version(Path("/usr")) is None or _system_libdir() is None:
        _apt_install_dds()
    version = _dds_version(Path("/usr"))
    libdir = _system_libdir()
    if version is None or libdir is None:
        raise SetupError("cyclonedds-dev was installed but /usr/include/dds/version.h or libddsc.so is missing")
    if version[:2] != REQUIRED_DDS:
        raise SetupError(
            f"the system CycloneDDS is {'.'.join(map(str, version))}; the G1 needs 0.10.x. Build "
            "releases/0.10.x and set CYCLONEDDS_HOME to its install prefix."
        )
    # The cyclonedds sdist expects one prefix with include/, lib/, bin/; plain /usr does not work.
    prefix = VENV / "cyclonedds-home"
    prefix.mkdir(parents=True, exist_ok=True)
    for name, target in (("include", Path("/usr/include")), ("lib", libdir), ("bin", Path("/usr/bin"))):
        link = prefix / name
        if link.is_symlink() or link.exists():
            link.unlink()
        link.symlink_to(target)
    return prefix


def _venv_python() -> Path:
    return VENV / "bin" / "python"


def _pip(python: Path) -> list[str]:
    return [str(python), "-m", "pip", "install", "-q", "--disable-pip-version-check"]


def _build_env() -> dict[str, str]:
    """The environment pip builds in: cyclonedds 0.10 has no wheel for CPython >= 3.11 (all the lock
    targets), so its sdist always builds against the C library."""
    return dict(os.environ, CYCLONEDDS_HOME=str(cyclonedds_home()))


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes() if path.is_file() else b"").hexdigest()


def _project_digest() -> str:
    """pyproject.toml and the C kernels' sources: a change to either re-installs (re-compiles) the project."""
    sources = [
        lockfile.PYPROJECT,
        *sorted(ROOT.glob("csrc/*.h")),
        *sorted(ROOT.glob("firmware_msgs/*.c")),
        *sorted(ROOT.glob("g1runtime/**/*.c")),
    ]
    return hashlib.sha256(b"".join(_digest(p).encode() for p in sources)).hexdigest()


def _stamped(stamp: Path, digest: str) -> bool:
    return stamp.is_file() and stamp.read_text().strip() == digest


def ensure_env() -> Path:
    """Create/refresh the virtual environment from the lock; return its python.

    A changed lock rebuilds the environment from scratch (so it stays exactly the lock); a changed
    pyproject.toml or C kernel only re-installs the project itself (console scripts, package data,
    the compiled kernels).
    """
    lock_stamp, project_stamp = VENV / ".installed-lock", VENV / ".installed-project"
    lock_digest, project_digest = _digest(lockfile.LOCK_PATH), _project_digest()
    if _venv_python().exists() and _stamped(lock_stamp, lock_digest) and _stamped(project_stamp, project_digest):
        return _venv_python()
    env = _build_env()
    if not _stamped(lock_stamp, lock_digest):
        lock = lockfile.load()
        if lock.target != lockfile.target():
            raise SetupError(
                f"requirements.lock is for {lock.target}, this interpreter ({sys.executable}) is "
                f"{lockfile.target()}. Run tools/dev.py with the interpreter the lock names, or make a lock "
                "for this one with `python3 tools/dev.py lock` and review the diff."
            )
        if VENV.exists():
            _log(f"requirements.lock changed or the last install did not finish: rebuilding {VENV}")
            for sub in ("bin", "lib", "lib64", "include", "pyvenv.cfg"):
                target = VENV / sub
                if target.is_dir() and not target.is_symlink():
                    shutil.rmtree(target)
                elif target.exists() or target.is_symlink():
                    target.unlink()
            project_stamp.unlink(missing_ok=True)
        _log(f"creating {VENV}")
        subprocess.run([sys.executable, "-m", "venv", str(VENV)], check=True)
        _log("installing requirements.lock (first run takes a few minutes)")
        pip = _pip(_venv_python()) + ["--require-hashes", "--no-deps"]
        with tempfile.TemporaryDirectory() as tmp:
            for section, extra in (("build", []), ("runtime", ["--no-build-isolation"])):
                req = Path(tmp) / f"{section}.txt"
                req.write_text(lock.section_text(section))
                subprocess.run(pip + extra + ["-r", str(req)], env=env, check=True)
        lock_stamp.write_text(lock_digest + "\n")
    _log("installing the project (editable, no dependencies: they are the lock's)")
    subprocess.run(_pip(_venv_python()) + ["--no-deps", "--no-build-isolation", "-e", str(ROOT)], env=env, check=True)
    project_stamp.write_text(project_digest + "\n")
    return _venv_python()


def refresh_lock(*, keep: bool = False) -> int:
    """Re-resolve requirements.lock from pyproject.toml with pip's resolver, in a scratch venv.

    `keep` (`tools/dev.py lock --keep`): every distribution already locked stays at its version, so
    a dependency added to pyproject comes in without moving anything else."""
    with tempfile.TemporaryDirectory() as tmp:
        venv = Path(tmp) / "venv"
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
        python = venv / "bin" / "python"
        constraints = Path(tmp) / "pins.txt"
        kept = [f"{p.name}=={p.version}" for p in lockfile.load().pins] if keep and lockfile.LOCK_PATH.is_file() else []
        constraints.write_text("".join(p + "\n" for p in (*lockfile.PINS, *kept)))
        report_path = Path(tmp) / "report.json"
        extras = ",".join(lockfile.LOCKED_EXTRAS)
        _log(f"resolving g1runtime[{extras}] + {', '.join(lockfile.BUILD_PACKAGES)} with {', '.join(lockfile.PINS)}")
        subprocess.run(
            _pip(python)
            + [
                "--dry-run",
                "--ignore-installed",
                "--report",
                str(report_path),
                "-c",
                str(constraints),
                f"{ROOT}[{extras}]",
                *lockfile.BUILD_PACKAGES,
                *lockfile.PINS,
            ],
            env=_build_env(),
            check=True,
        )
        lock = lockfile.from_pip_report(
            json.loads(report_path.read_text()), target_name=lockfile.target(), digest=lockfile.pyproject_digest()
        )
    lockfile.LOCK_PATH.write_text(lock.render())
    _log(f"wrote {lockfile.LOCK_PATH.name}: {len(lock.pins)} distributions for {lock.target}")
    return 0


def main(argv: list[str]) -> int:
    commands = {
        "setup": None,
        "demo": ["-m", "g1runtime.cli.demo"],
        "test": ["-m", "pytest", "-q"],
        "bench": ["-m", "g1runtime.bench.suite"],
        "fmt": None,
        "lock": None,
    }
    if not argv or argv[0] not in commands:
        print(f"usage: python3 tools/dev.py {{{'|'.join(commands)}}} [args…]", file=sys.stderr)
        return 2
    name, rest = argv[0], argv[1:]
    try:
        if name == "lock":
            return refresh_lock(keep="--keep" in rest)
        python = ensure_env()
    except (SetupError, lockfile.LockError, subprocess.CalledProcessError) as exc:
        print(f"[dev] setup failed: {exc}", file=sys.stderr)
        return 1
    if name == "fmt":  # what tests/test_style.py checks, applied: the formatter, then the linter's safe fixes
        for step in (["format", "."], ["check", "--fix", "."]):
            status = subprocess.run([str(python), "-m", "ruff", *step], cwd=ROOT).returncode
            if status:
                return status
        return 0
    if commands[name] is None:
        return 0
    return subprocess.run([str(python), *commands[name], *rest], cwd=ROOT).returncode


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
