"""The formatter and the linter are part of the test command: `ruff format --check` and `ruff check`
over every package, the tools and the tests ([tool.ruff] in pyproject.toml; `python3 tools/dev.py fmt`
applies both)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _ruff(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "ruff", *args], cwd=ROOT, capture_output=True, text=True, timeout=120)


def test_the_tree_is_formatted():
    result = _ruff("format", "--check", ".")
    assert result.returncode == 0, f"run `python3 tools/dev.py fmt`:\n{result.stdout}{result.stderr}"


def test_the_linter_finds_nothing():
    result = _ruff("check", "--output-format", "concise", ".")
    assert result.returncode == 0, f"ruff check:\n{result.stdout}{result.stderr}"


def test_the_configured_linter_rejects_an_unused_import_and_an_unsorted_block(tmp_path):
    """The same configuration fails on a bad file, so a passing run above means something."""
    bad = tmp_path / "bad.py"
    bad.write_text("import sys\nimport os\n\nprint(os.sep)\n")
    result = _ruff("check", "--output-format", "concise", "--config", str(ROOT / "pyproject.toml"), str(bad))
    assert result.returncode == 1 and "F401" in result.stdout and "I001" in result.stdout, result.stdout
