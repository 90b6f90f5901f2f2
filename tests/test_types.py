"""The type checker is part of the test command: mypy over every package ([tool.mypy] in pyproject.toml)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _mypy(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "mypy", *args], cwd=ROOT, capture_output=True, text=True, timeout=300)


def test_every_package_type_checks():
    result = _mypy()
    assert result.returncode == 0, f"mypy found type errors:\n{result.stdout}{result.stderr}"
    assert "Success" in result.stdout


def test_the_configured_checker_rejects_a_type_error(tmp_path):
    """The same configuration fails on a wrong call, so a passing run above means something."""
    bad = tmp_path / "bad_call.py"
    bad.write_text("from firmware_msgs.crc import crc_of_image\n\ncrc_of_image('not an array', 3)\n")
    result = _mypy(str(bad))
    assert result.returncode == 1, result.stdout + result.stderr
    assert "bad_call.py:3: error" in result.stdout
