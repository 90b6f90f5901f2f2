"""The SDK-recorded wire vectors in tests/vectors (bytes as Unitree's own SDK serialises them)."""

from __future__ import annotations

from tests.support import ROOT

VECTORS_DIR = ROOT / "tests" / "vectors"


def load_vector(name: str) -> bytes:
    """The framed bytes of vector `name` (e.g. "lowstate_pattern")."""
    return (VECTORS_DIR / f"{name}.cdr").read_bytes()
