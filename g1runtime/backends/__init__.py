"""The one place that knows the real robot from the MuJoCo mirror: `make_backend(config)`.

Each kind has its config type and its implementation (`real`, `mirror`); both hand the control
loop the same thing, a controller-side `Transport`, and differ only before the first command and in
what they add to a session (`SessionExtras`).
"""

from __future__ import annotations

from g1runtime.backends.base import Backend, PreflightError, SessionExtras, WireConfig, wait_for_state
from g1runtime.backends.mirror import MirrorBackend, MirrorConfig
from g1runtime.backends.real import RealBackend, RealConfig
from g1runtime.backends.supervisor import SupervisorConfig

BackendConfig = RealConfig | MirrorConfig
BACKENDS = {"real": RealConfig, "mujoco": MirrorConfig}
"""`--backend` name → config type."""


def make_backend(config: BackendConfig) -> Backend:
    if isinstance(config, RealConfig):
        return RealBackend(config)
    if isinstance(config, MirrorConfig):
        return MirrorBackend(config)
    raise TypeError(f"no backend for {type(config).__name__}")


__all__ = [
    "BACKENDS",
    "Backend",
    "BackendConfig",
    "MirrorBackend",
    "MirrorConfig",
    "PreflightError",
    "RealBackend",
    "RealConfig",
    "SessionExtras",
    "SupervisorConfig",
    "WireConfig",
    "make_backend",
    "wait_for_state",
]
