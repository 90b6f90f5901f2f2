"""The rsl-rl-lib releases the trainer and exporter are written for, checked before first use.

rsl-rl-lib changes its API within minor releases (5.5.2 dropped `as_onnx(verbose=...)`), so an
unsupported release gets one clear message naming the range instead of a TypeError deep inside.
"""

from __future__ import annotations

import importlib.metadata
import inspect

from packaging.specifiers import SpecifierSet

RSL_RL_RANGE = ">=5.5,<5.6"
"""Keep equal to the train extra's range in pyproject.toml (a test checks)."""
RSL_RL_SUPPORTED = SpecifierSet(RSL_RL_RANGE)


class UnsupportedRslRl(RuntimeError):
    pass


def check_rsl_rl(version: str | None = None) -> str:
    """The installed rsl-rl-lib version; UnsupportedRslRl when it is missing or outside the range."""
    if version is None:
        try:
            version = importlib.metadata.version("rsl-rl-lib")
        except importlib.metadata.PackageNotFoundError:
            raise UnsupportedRslRl(
                f"rsl-rl-lib is not installed; the trainer needs rsl-rl-lib{RSL_RL_RANGE} "
                "(python3 tools/dev.py setup installs the locked one)"
            ) from None
    if not RSL_RL_SUPPORTED.contains(version, prereleases=True):
        raise UnsupportedRslRl(
            f"rsl-rl-lib {version} is installed; g1runtime.train supports rsl-rl-lib{RSL_RL_RANGE} "
            "(the version requirements.lock pins). Reinstall with `python3 tools/dev.py setup`."
        )
    return version


def onnx_wrapper(actor):
    """rsl_rl's export wrapper of `actor` (normalizer → MLP → mean), whichever 5.5.x signature."""
    check_rsl_rl()
    if "verbose" in inspect.signature(actor.as_onnx).parameters:
        return actor.as_onnx(verbose=False)
    return actor.as_onnx()
