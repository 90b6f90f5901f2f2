"""Shared test helpers: the wire vectors, loopback waiting and ids, a peer process, a fake robot, ONNX actors."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
"""The repository root (peer processes run there, with it on PYTHONPATH)."""
