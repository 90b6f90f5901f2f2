"""The mirror's Unitree remote: what ends up in `LowState_.wireless_remote`.

Three sources, merged every time a state is published (keys OR-ed, sticks summed and clipped
to [-1, 1]):

* **Script** (`--remote "start@1,A@3,select@10"`): comma-separated items `WHAT@T[:DUR]`, T in
  simulated seconds. WHAT is one key or several joined with `+` (`L2+R2@2`), names as in
  `firmware_msgs.remote.Key`, case-insensitive; a key is held for DUR seconds (default 0.1).
  WHAT may also be a stick assignment `lx|ly|rx|ry=VALUE` (`ly=0.5@4`): held from T on, or for
  DUR seconds if given.
* **Keyboard** in the MuJoCo viewer. The passive viewer reports key *presses* only (no releases),
  so a button press holds the key for `keyboard_press_s` (0.25 s, long enough to chord L2+R2),
  and stick keys nudge a latched stick by ±0.25 per press. Layout as unitree_mujoco's keyboard
  joystick where it can be:

  | keys | remote |
  |---|---|
  | A, B, X, Y | A, B, X, Y |
  | Tab / Esc | start / select |
  | Left Ctrl / Left Shift | L1 / L2 |
  | Right Ctrl / Right Shift | R1 / R2 |
  | arrows | D-pad up/down/left/right |
  | 1 / 2 | F1 / F2 |
  | I / K | ly + / − (forward / back) |
  | L / J | lx + / − (right / left) |
  | O / U | rx + / − |
  | Space | all sticks back to 0 |

  The viewer keeps its own meaning for some of these keys (e.g. Tab toggles its left panel,
  Space pauses its clock, letters toggle visual flags); the remote sees them as well. Not
  checked on a display here (this machine has none).

* **Gamepad** on `/dev/input/js0` through the Linux joystick API (8-byte `js_event`s; no extra
  dependency), read in a daemon thread; absent device → no gamepad, silently. Layout of the
  kernel's xpad driver (Xbox-style pads): buttons A0 B1 X2 Y3, LB→L1 4, RB→R1 5, Back→select 6,
  Start→start 7, Guide→F1 8; axes LX 0, LY 1 (down +, negated so forward is +), LT 2 (→ L2 when
  more than half pressed), RX 3, RY 4 (negated), RT 5 (→ R2), D-pad hat 6/7.
"""

from __future__ import annotations

import logging
import math
import os
import select
import struct
import threading
from dataclasses import dataclass

from firmware_msgs import remote as remote_bytes
from firmware_msgs.remote import Key, RemoteState

logger = logging.getLogger(__name__)

STICKS = ("lx", "ly", "rx", "ry")
DEFAULT_PRESS_S = 0.1
"""How long a scripted key is held unless the item says otherwise."""


# ----------------------------------------------------------------------------------- script


@dataclass(frozen=True, kw_only=True)
class RemoteEvent:
    """One scripted remote action."""

    t_s: float
    """Simulated time it starts."""
    keys: Key = Key(0)
    """Keys held from t_s for duration_s."""
    stick: str | None = None
    """lx, ly, rx or ry, for a stick assignment."""
    value: float = 0.0
    """Stick value in [-1, 1]."""
    duration_s: float | None = DEFAULT_PRESS_S
    """How long it lasts; None = from t_s on (stick assignments only)."""

    def active(self, t_s: float) -> bool:
        return self.t_s <= t_s and (self.duration_s is None or t_s < self.t_s + self.duration_s)


def _key_names() -> str:
    return ", ".join(Key.__members__)


def parse_remote_script(text: str) -> tuple[RemoteEvent, ...]:
    """Events of a `--remote` script (see the module docstring), sorted by time."""
    events = []
    for raw in (text or "").split(","):
        item = raw.strip()
        if not item:
            continue
        what, sep, when = item.partition("@")
        if not sep or not what.strip():
            raise ValueError(f"remote script item {item!r}: expected WHAT@TIME, e.g. 'start@1' or 'ly=0.5@4:2'")
        t_text, _, d_text = when.partition(":")
        try:
            t_s = float(t_text)
            duration = float(d_text) if d_text else None
        except ValueError:
            raise ValueError(
                f"remote script item {item!r}: time {when!r} is not a number of "
                f"seconds (expected TIME or TIME:DURATION)"
            ) from None
        if not (math.isfinite(t_s) and t_s >= 0) or (duration is not None and not duration > 0):
            raise ValueError(f"remote script item {item!r}: expected a time >= 0 and a duration > 0")
        what = what.strip()
        if "=" in what:
            stick, _, v_text = what.partition("=")
            stick = stick.strip().lower()
            try:
                value = float(v_text)
            except ValueError:
                value = math.nan
            if stick not in STICKS or not -1.0 <= value <= 1.0:
                raise ValueError(
                    f"remote script item {item!r}: expected a stick assignment lx|ly|rx|ry=VALUE with VALUE in [-1, 1]"
                )
            events.append(RemoteEvent(t_s=t_s, stick=stick, value=value, duration_s=duration))
            continue
        keys = Key(0)
        for name in what.split("+"):
            try:
                keys |= Key[name.strip().upper()]
            except KeyError:
                raise ValueError(
                    f"remote script item {item!r}: unknown key {name.strip()!r}; "
                    f"expected one of {_key_names()} (joined with '+'), or a stick "
                    f"assignment like ly=0.5"
                ) from None
        events.append(RemoteEvent(t_s=t_s, keys=keys, duration_s=duration or DEFAULT_PRESS_S))
    return tuple(sorted(events, key=lambda e: e.t_s))


class ScriptedRemote:
    """Keys and sticks of a script at a simulated time; constant between change points."""

    def __init__(self, events: tuple[RemoteEvent, ...]):
        self.events = tuple(sorted(events, key=lambda e: e.t_s))
        changes = set()
        for e in self.events:
            changes.add(e.t_s)
            if e.duration_s is not None:
                changes.add(e.t_s + e.duration_s)
        self._changes = sorted(changes)
        self._valid = (math.inf, -math.inf)  # [from, until) of the cached value
        self._cached: tuple[Key, dict[str, float]] = (Key(0), {})

    def at(self, t_s: float) -> tuple[Key, dict[str, float]]:
        lo, hi = self._valid
        if lo <= t_s < hi:
            return self._cached
        keys = Key(0)
        sticks: dict[str, float] = {}
        for e in self.events:
            if e.t_s > t_s:
                break
            if e.active(t_s):
                if e.stick is None:
                    keys |= e.keys
                else:
                    sticks[e.stick] = e.value  # the later assignment wins
        before = [c for c in self._changes if c <= t_s]
        after = [c for c in self._changes if c > t_s]
        self._valid = (before[-1] if before else -math.inf, after[0] if after else math.inf)
        self._cached = (keys, sticks)
        return self._cached


# ----------------------------------------------------------------------------------- keyboard

# GLFW key codes (what mujoco.viewer's key_callback receives).
_GLFW_SPACE = 32
_GLFW_ESCAPE, _GLFW_TAB = 256, 258
_GLFW_RIGHT, _GLFW_LEFT, _GLFW_DOWN, _GLFW_UP = 262, 263, 264, 265
_GLFW_LSHIFT, _GLFW_LCTRL, _GLFW_RSHIFT, _GLFW_RCTRL = 340, 341, 344, 345

KEYBOARD_KEYS: dict[int, Key] = {
    ord("A"): Key.A,
    ord("B"): Key.B,
    ord("X"): Key.X,
    ord("Y"): Key.Y,
    _GLFW_TAB: Key.START,
    _GLFW_ESCAPE: Key.SELECT,
    _GLFW_LCTRL: Key.L1,
    _GLFW_LSHIFT: Key.L2,
    _GLFW_RCTRL: Key.R1,
    _GLFW_RSHIFT: Key.R2,
    _GLFW_UP: Key.UP,
    _GLFW_DOWN: Key.DOWN,
    _GLFW_LEFT: Key.LEFT,
    _GLFW_RIGHT: Key.RIGHT,
    ord("1"): Key.F1,
    ord("2"): Key.F2,
}
"""Viewer key → remote button."""
KEYBOARD_STICKS: dict[int, tuple[str, float]] = {
    ord("I"): ("ly", +1.0),
    ord("K"): ("ly", -1.0),
    ord("L"): ("lx", +1.0),
    ord("J"): ("lx", -1.0),
    ord("O"): ("rx", +1.0),
    ord("U"): ("rx", -1.0),
}
"""Viewer key → (stick, direction of one nudge)."""
STICK_NUDGE = 0.25


class KeyboardRemote:
    """Viewer key presses → held buttons and latched sticks. `on_key` may run in any thread."""

    def __init__(self, press_s: float = 0.25):
        self.press_s = press_s
        self._pending: list[Key] = []
        self._held: list[tuple[float, Key]] = []  # (until, keys)
        self.sticks = {s: 0.0 for s in STICKS}

    @property
    def idle(self) -> bool:
        """Nothing pressed, pending or deflected."""
        return not self._pending and not self._held and not any(self.sticks.values())

    def on_key(self, keycode: int) -> None:
        if keycode in KEYBOARD_KEYS:
            self._pending.append(KEYBOARD_KEYS[keycode])  # list.append is atomic under the GIL
        elif keycode in KEYBOARD_STICKS:
            stick, sign = KEYBOARD_STICKS[keycode]
            self.sticks[stick] = max(-1.0, min(1.0, self.sticks[stick] + sign * STICK_NUDGE))
        elif keycode == _GLFW_SPACE:
            self.sticks = {s: 0.0 for s in STICKS}

    def keys_at(self, t_s: float) -> Key:
        if self._pending:
            pending, self._pending = self._pending, []
            self._held += [(t_s + self.press_s, k) for k in pending]
        if not self._held:
            return Key(0)
        self._held = [(until, k) for until, k in self._held if t_s < until]
        keys = Key(0)
        for _, k in self._held:
            keys |= k
        return keys


# ----------------------------------------------------------------------------------- gamepad

_JS_EVENT = struct.Struct("<IhBB")  # time ms, value, type, number
_JS_BUTTON, _JS_AXIS, _JS_INIT = 0x01, 0x02, 0x80
GAMEPAD_BUTTONS: dict[int, Key] = {
    0: Key.A,
    1: Key.B,
    2: Key.X,
    3: Key.Y,
    4: Key.L1,
    5: Key.R1,
    6: Key.SELECT,
    7: Key.START,
    8: Key.F1,
}
"""xpad button number → remote key."""
_AXIS_MAX = 32767.0
_DEADZONE = 0.05


class GamepadRemote:
    """A Linux joystick device read in a daemon thread; `open` returns None when absent."""

    def __init__(self, fd: int, path: str):
        self.path = path
        self._fd = fd
        self._buttons = Key(0)
        self._axes: dict[int, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, name=f"gamepad {path}", daemon=True)
        self._thread.start()

    @classmethod
    def open(cls, path: str | None) -> GamepadRemote | None:
        if not path:
            return None
        try:
            fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
        except OSError as exc:
            logger.debug("no gamepad at %s (%s)", path, exc.strerror)
            return None
        logger.info("gamepad %s opened (xpad layout, see g1runtime.mirror.virtual_remote)", path)
        return cls(fd, path)

    def _read(self) -> None:
        buffer = b""
        try:
            while not self._stop.is_set():
                ready, _, _ = select.select([self._fd], [], [], 0.2)
                if not ready:
                    continue
                chunk = os.read(self._fd, _JS_EVENT.size * 32)
                if not chunk:
                    break
                buffer += chunk
                while len(buffer) >= _JS_EVENT.size:
                    _, value, kind, number = _JS_EVENT.unpack_from(buffer)
                    buffer = buffer[_JS_EVENT.size :]
                    self._apply(value, kind & ~_JS_INIT, number)
        except OSError as exc:
            logger.warning("gamepad %s stopped: %s", self.path, exc)
        finally:
            try:
                os.close(self._fd)
            except OSError:
                pass

    def _apply(self, value: int, kind: int, number: int) -> None:
        if kind == _JS_BUTTON and number in GAMEPAD_BUTTONS:
            key = GAMEPAD_BUTTONS[number]
            self._buttons = Key(self._buttons | key) if value else Key(self._buttons & ~key)
        elif kind == _JS_AXIS:
            self._axes = {**self._axes, number: value / _AXIS_MAX}  # copy: readers never see a torn dict

    def state(self) -> tuple[Key, dict[str, float]]:
        axes = self._axes

        def axis(n: int, sign: float = 1.0) -> float:
            v = sign * axes.get(n, 0.0)
            return 0.0 if abs(v) < _DEADZONE else max(-1.0, min(1.0, v))

        keys = self._buttons
        if axes.get(2, -1.0) > 0.0:
            keys |= Key.L2
        if axes.get(5, -1.0) > 0.0:
            keys |= Key.R2
        hat_x, hat_y = axes.get(6, 0.0), axes.get(7, 0.0)
        if hat_x < -0.5:
            keys |= Key.LEFT
        elif hat_x > 0.5:
            keys |= Key.RIGHT
        if hat_y < -0.5:
            keys |= Key.UP
        elif hat_y > 0.5:
            keys |= Key.DOWN
        return Key(keys), {"lx": axis(0), "ly": axis(1, -1.0), "rx": axis(3), "ry": axis(4, -1.0)}

    def close(self) -> None:
        self._stop.set()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)


# ----------------------------------------------------------------------------------- merged

_NEUTRAL = RemoteState()


class VirtualRemote:
    """Script + keyboard + gamepad → the 40 wireless_remote bytes at a simulated time.

    `sample(t_s)` returns the same bytes object while nothing changes, so a caller can skip
    copying with an identity check.
    """

    def __init__(
        self,
        events: tuple[RemoteEvent, ...] = (),
        *,
        gamepad: GamepadRemote | None = None,
        keyboard: KeyboardRemote | None = None,
    ):
        self.script = ScriptedRemote(events) if events else None
        self.keyboard = keyboard if keyboard is not None else KeyboardRemote()
        self.gamepad = gamepad
        self._last_state = RemoteState()
        self._last_bytes = remote_bytes.encode(self._last_state)
        self._neutral = True

    def state_at(self, t_s: float) -> RemoteState:
        keys = self.keyboard.keys_at(t_s)
        sticks = dict(self.keyboard.sticks)
        for source in (self.script.at(t_s) if self.script else None, self.gamepad.state() if self.gamepad else None):
            if source is None:
                continue
            k, s = source
            keys |= k
            for name, value in s.items():
                sticks[name] = sticks.get(name, 0.0) + value
        clip = {name: max(-1.0, min(1.0, sticks.get(name, 0.0))) for name in STICKS}
        return RemoteState(keys=Key(keys), **clip)

    def sample(self, t_s: float) -> bytes:
        if self._neutral and self.script is None and self.gamepad is None and self.keyboard.idle:
            return self._last_bytes  # the common headless case costs one property check
        state = self.state_at(t_s)
        if state != self._last_state:
            self._last_state = state
            self._last_bytes = remote_bytes.encode(state)
            self._neutral = state == _NEUTRAL
        return self._last_bytes

    def close(self) -> None:
        if self.gamepad is not None:
            self.gamepad.close()
