"""Where the shipped policies live: the repository's top-level `policies/`, or `$G1RUNTIME_POLICIES`.

The policies are data of the checkout, not of the package (they are trained and committed beside
their training records), and g1runtime is installed editable from that checkout. So the one place
that knows the layout is here: `policies_dir()` is `$G1RUNTIME_POLICIES` when set, else the
`policies/` beside the installed `g1runtime` package. A missing file names both ways out.
"""

from __future__ import annotations

import importlib.resources
import os
from pathlib import Path

POLICIES_ENV = "G1RUNTIME_POLICIES"
"""Environment variable that points at another policies directory (a deployment without the checkout)."""


def policies_dir() -> Path:
    """The directory shipped policies are read from (not checked: `missing_hint` explains a miss)."""
    override = os.environ.get(POLICIES_ENV)
    if override:
        return Path(override)
    package = Path(str(importlib.resources.files("g1runtime")))
    return package.parent / "policies"


def missing_hint(path: Path) -> str:
    """What to do when `path`, one of the shipped policy files, is not there ("" for other paths)."""
    folder = policies_dir()
    if path.parent.resolve() != folder.resolve():
        return ""
    return (
        f"; shipped policies are read from {folder} (the checkout's top-level policies/, or "
        f"${POLICIES_ENV} when set): install g1runtime editable from its checkout, set "
        f"{POLICIES_ENV}, or pass the policy file explicitly"
    )
