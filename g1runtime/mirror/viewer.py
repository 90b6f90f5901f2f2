"""The mirror's optional MuJoCo window (passive viewer) with the virtual remote on the keyboard.

Only opens when asked (not headless) and a display exists; any failure to open (no GL, no window
system) leaves the mirror running headless. Syncing copies the physics state under the mirror's
lock; closing the window stops the mirror.
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import mujoco  # imported only when a window opens

logger = logging.getLogger(__name__)


class MirrorViewer:
    """A passive viewer on the mirror's model and data; `open()` returns None when there is none."""

    def __init__(self, handle: Any, lock: threading.RLock):
        self._handle = handle
        self._lock = lock

    @classmethod
    def open(
        cls,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        *,
        headless: bool,
        key_callback: Callable[[int], None],
        lock: threading.RLock,
    ) -> MirrorViewer | None:
        if headless:
            return None
        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            logger.info("no display (DISPLAY/WAYLAND_DISPLAY unset): running headless")
            return None
        try:
            import mujoco.viewer

            from g1runtime.sim.camera import track_chair

            handle = mujoco.viewer.launch_passive(model, data, key_callback=key_callback)
            with handle.lock():
                track_chair(handle.cam, model)  # the robot stays in view when the chair rolls away
        except Exception as exc:  # noqa: BLE001 - no GL, no window: the mirror still works headless
            logger.warning("viewer could not open (%s); running headless", exc)
            return None
        logger.info(
            "viewer open; remote keys: Tab start, Esc select, A/B/X/Y, Shift L2/R2, Ctrl L1/R1, "
            "arrows D-pad, I/K J/L U/O sticks, Space centres (g1runtime.mirror.virtual_remote)"
        )
        return cls(handle, lock)

    def sync(self) -> bool:
        """Sync the viewer; False once its window was closed (the mirror then stops)."""
        if not self._handle.is_running():
            logger.info("viewer closed: stopping the mirror")
            return False
        with self._lock:
            self._handle.sync()
        return True

    def close(self) -> None:
        try:
            self._handle.close()
        except Exception:  # the window may already be gone
            logger.debug("viewer close failed", exc_info=True)
