"""Rollouts as Ray tasks: `g1eval --ray [ADDRESS]`, for sweeps larger than one machine's pool.

`run_rollout` is a pure function of a picklable `RolloutSpec`, so each rollout is one Ray task
(`num_cpus=1`) and the results come back as they complete (`ray.wait`). `ray` is an optional
extra (`pip install 'g1runtime[ray]'`; the lock has it): it is imported when a session opens,
never when this module is.

Local or a cluster. With no address, `ray_session` starts a Ray of its own on this machine and
confines it to loopback — the project's rule is that nothing listens beyond loopback unless the
user asks for it. `_node_ip_address="127.0.0.1"` alone does not do that: ray.init turns a loopback
node address into the machine's routable one unless `RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0` (the
single-machine mode Ray uses on macOS and Windows), so that is set before ray is imported; with the
node on 127.0.0.1 the GCS, the raylet, the runtime-env agent and every worker bind 127.0.0.1 only.
No dashboard, no usage stats (`RAY_USAGE_STATS_ENABLED=0`). Ray 2.61 authenticates every cluster
with a token (RAY_AUTH_MODE=token, its default); a bare `ray.init()` would write a new token to
~/.ray/auth_token, which outlives the run. Our local Ray lives and dies with g1eval, so it gets a
token made for it alone, in the environment its processes inherit (RAY_AUTH_TOKEN), and nothing is
left in the home directory; a token the user set (RAY_AUTH_TOKEN, RAY_AUTH_TOKEN_PATH) is kept.
The session refuses to run if the node still came up on another address (a `ray` imported
earlier in this process, before the setting).
That local Ray shares its fate with this process: `ray.shutdown()` runs in a `finally` (Ctrl-C,
SIGTERM as KeyboardInterrupt: ray.init's own SIGTERM handler, an exit(1), is put back to the
caller's), Ray starts GCS and raylet with PR_SET_PDEATHSIG, and a reaper (g1runtime.system.reaper)
ends the raylet's agents, which a SIGKILL would otherwise leave running for a minute. With an
address, the session connects (`ray.init(address=...)`) and leaves the cluster running when it
disconnects; an address on loopback gets the same driver confinement, any other is the user
asking for a network.

A failed rollout fails the run with one line naming its label (`RolloutFailed`); the tasks still
pending are cancelled. Ray retries a task whose worker died (its default), never one that raised.
"""

from __future__ import annotations

import ipaddress
import logging
import os
import secrets
import signal
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

from g1runtime.eval.rollout import RolloutResult, RolloutSpec, run_rollout
from g1runtime.system.reaper import start_reaper, stop_reaper

log = logging.getLogger(__name__)

LOCAL = "local"
"""The address that means: start a Ray of our own on this machine, on loopback."""
INSTALL_HINT = "pip install 'g1runtime[ray]', or `python3 tools/dev.py setup` (requirements.lock includes ray)"
CONFINED_ENV = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_USAGE_STATS_ENABLED": "0"}
"""Set while a session on this machine opens (inherited by the Ray processes it starts): node on
127.0.0.1, no telemetry. Read by ray when it is imported, so before the first `import ray`."""
_WAIT_S = 0.5
"""`ray.wait` timeout: a signal (Ctrl-C, SIGTERM) is handled within this."""


class RayBackendError(RuntimeError):
    """Ray could not be used: it did not start, could not be reached, or is not confined."""


class RayNotInstalled(RayBackendError):
    """The optional `ray` extra is missing."""


class RayAuthError(RayBackendError):
    """The cluster wants a token this machine does not have (or another one)."""


TOKEN_HINT = (
    "copy the head's token (`ray get-auth-token` on the head) to ~/.ray/auth_token here, or point "
    "RAY_AUTH_TOKEN_PATH at a file holding it (README: Evaluation at scale)"
)


class RolloutFailed(RuntimeError):
    """A rollout task failed; the message is one line that names the rollout."""

    def __init__(self, label: str, reason: str):
        super().__init__(f"rollout {label!r} failed on Ray: {reason}")
        self.label = label


def is_loopback(address: str) -> bool:
    """Whether a Ray address (`host[:port]`, `localhost`, `[::1]:port`) names this machine's loopback."""
    host = address.removeprefix("ray://")
    if host.startswith("["):
        host = host[1:].partition("]")[0]
    elif host.count(":") == 1:
        host = host.partition(":")[0]
    if host == "localhost":
        return True
    try:
        ip = ipaddress.ip_address(host)
    except ValueError:
        return False
    mapped = getattr(ip, "ipv4_mapped", None)  # ::ffff:127.0.0.1, as a dual-stack socket shows 127.0.0.1
    return (mapped or ip).is_loopback


def _one_line(text: str, *, last: bool = False) -> str:
    lines = [ln.strip() for ln in str(text).splitlines() if ln.strip()]
    return (lines[-1] if last else lines[0]) if lines else ""


def _reason(ray: Any, exc: BaseException) -> str:
    """The cause of a failed task in one line: the rollout's own exception, not Ray's traceback
    (whose last line is the message when there is no cause object)."""
    cause = getattr(exc, "cause", None)
    if isinstance(exc, ray.exceptions.RayTaskError) and isinstance(cause, BaseException):
        return f"{type(cause).__name__}: {_one_line(str(cause)) or '(no message)'}"
    return f"{type(exc).__name__}: {_one_line(str(exc), last=True)}"


class RaySession:
    """An open Ray (ours on this machine, or a cluster) that runs rollouts as tasks."""

    def __init__(self, ray: Any, *, address: str):
        self._ray = ray
        self.address = address
        self._remote = ray.remote(num_cpus=1)(run_rollout)

    @property
    def cpus(self) -> int:
        """CPUs the Ray cluster has (what limits concurrent rollouts when nothing else does)."""
        return int(self._ray.cluster_resources().get("CPU", 0))

    def run(
        self,
        specs: Sequence[RolloutSpec],
        *,
        max_in_flight: int | None = None,
        on_result: Callable[[RolloutResult], None] = lambda r: None,
    ) -> list[RolloutResult]:
        """Run `specs` as tasks, at most `max_in_flight` at once (None: all submitted, Ray schedules
        them on its CPUs); `on_result` after each; results in completion order."""
        ray = self._ray
        pending: dict[Any, RolloutSpec] = {}
        todo = list(reversed(specs))
        results: list[RolloutResult] = []
        try:
            while todo or pending:
                while todo and (max_in_flight is None or len(pending) < max_in_flight):
                    spec = todo.pop()
                    pending[self._remote.remote(spec)] = spec
                done, _ = ray.wait(list(pending), num_returns=1, timeout=_WAIT_S)
                for ref in done:
                    spec = pending.pop(ref)
                    try:
                        result = ray.get(ref)
                    except ray.exceptions.RayError as exc:
                        raise RolloutFailed(spec.label, _reason(ray, exc)) from None
                    results.append(result)
                    on_result(result)
        finally:
            for ref in pending:  # on a failure or an interrupt: nothing keeps running for us
                try:
                    ray.cancel(ref, force=True)
                except Exception as exc:  # noqa: BLE001 - best effort, the session shuts down next
                    log.debug("cancelling a pending rollout: %s", exc)
        return results


def _import_ray() -> Any:
    try:
        import ray
    except ImportError as exc:
        raise RayNotInstalled(f"--ray needs the optional 'ray' package ({exc}); install it: {INSTALL_HINT}") from None
    return ray


@contextmanager
def _environment(values: dict[str, str]) -> Iterator[None]:
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def _local_token_env() -> dict[str, str]:
    """RAY_AUTH_TOKEN for a Ray of our own: a fresh token unless the user gave one or turned auth off."""
    given = any(os.environ.get(k) for k in ("RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH"))
    if given or os.environ.get("RAY_AUTH_MODE", "").lower() == "disabled":
        return {}
    return {"RAY_AUTH_TOKEN": secrets.token_hex(32)}


def _init(ray: Any, address: str, *, num_cpus: int | None, verbose: bool) -> None:
    quiet = {"logging_level": logging.DEBUG if verbose else logging.WARNING, "log_to_driver": verbose}
    main_thread = threading.current_thread() is threading.main_thread()
    sigterm = signal.getsignal(signal.SIGTERM) if main_thread else None
    try:
        if address == LOCAL:
            ray.init(address=LOCAL, _node_ip_address="127.0.0.1", include_dashboard=False, num_cpus=num_cpus, **quiet)
        else:
            ray.init(address=address, **quiet)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        what = "could not start a local Ray" if address == LOCAL else f"could not connect to Ray at {address!r}"
        if isinstance(exc, ray.exceptions.AuthenticationError):
            invalid = "incorrect" in str(exc) or "invalid" in str(exc).lower()
            raise RayAuthError(
                f"{what}: the cluster uses token authentication and this machine has "
                f"{'another' if invalid else 'no'} token; {TOKEN_HINT}"
            ) from None
        raise RayBackendError(f"{what}: {_one_line(str(exc))}") from None
    finally:
        if sigterm is not None:  # ray.init takes SIGTERM (an exit(1) handler): give it back to the caller's stop path
            signal.signal(signal.SIGTERM, sigterm)


@contextmanager
def ray_session(address: str = LOCAL, *, num_cpus: int | None = None, verbose: bool = False) -> Iterator[RaySession]:
    """Open Ray — `LOCAL`: start one on this machine, on loopback, with `num_cpus` (None: one per
    core); else connect to the cluster at `address` — and shut it down (or disconnect) on exit."""
    confined = address == LOCAL or is_loopback(address)
    env = {**(CONFINED_ENV if confined else {}), **(_local_token_env() if address == LOCAL else {})}
    with _environment(env):
        ray = _import_ray()
        reaper = start_reaper() if address == LOCAL else None
        try:
            _init(ray, address, num_cpus=num_cpus, verbose=verbose)
            node_ip = ray.util.get_node_ip_address()
            if confined and not is_loopback(node_ip):
                raise RayBackendError(
                    f"Ray came up on {node_ip}, not on loopback: `ray` was imported in this process before "
                    "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 was set; run g1eval in a fresh process"
                )
            log.info(
                "Ray %s: %s CPUs, node %s",
                "started on this machine" if address == LOCAL else f"at {address}",
                ray.cluster_resources().get("CPU", 0),
                node_ip,
            )
            yield RaySession(ray, address=address)
        finally:
            ray.shutdown()
            if reaper is not None:
                stop_reaper(reaper)
