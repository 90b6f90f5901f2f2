"""Offline replay: the recorded states through the runtime's own loop, as fast as it runs.

Nothing here re-implements the runtime: a `ControlLoop` is built with the recorded `LoopConfig`
over a `ReplayTransport` that holds, before each tick, exactly the LowState_ and torso IMU
samples that tick consumed (by transport seq), and `ControlLoop.step(t)` runs the tick at its
recorded loop time. What the loop carries between ticks (measured state, last action,
observation history, state machine, ramp blends, staleness counters, remote key edges) then
evolves as it did; what came from outside it is replayed too: the command source's value
(`wanted`), the operator events the tick took, and the time `t`.

With the recorded policy every tick must give the same targets, gains, state, faults and LowCmd_
bytes (`ReplayResult.mismatch` names the first tick and joint that differ). With another policy
the replay is open loop (the states are the recorded ones) and reports how far its targets are
from the recorded ones per joint, and where its safety layer intervened.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from firmware_msgs.codec import decode_lowcmd
from firmware_msgs.g1_joints import JOINT_NAMES, NUM_JOINTS
from g1runtime.policy import LoadedPolicy, load_policy
from g1runtime.policy.observations import ImuSource
from g1runtime.record import schema as S
from g1runtime.record.reader import Recording, RecordingError, targets_of
from g1runtime.runtime.loop import ControlLoop, LoopConfig, LoopError, TickRecord
from g1runtime.runtime.state_machine import Event
from g1runtime.transport.base import Role, Sample, Topic, WriterInfo

log = logging.getLogger(__name__)


class ReplayTransport:
    """A controller-side transport whose latest samples are set by the replay, one tick at a time."""

    role = Role.CONTROLLER
    supports_rpc = False

    def __init__(self):
        self._latest: dict[Topic, Sample] = {}
        self.sent: bytes | None = None

    def serve(self, topic: Topic, seq: int, data: bytes) -> None:
        current = self._latest.get(topic)
        if current is None or current.seq != seq or current.data != data:
            self._latest[topic] = Sample(data=data, t_recv_ns=0, seq=seq)

    def publish(self, topic: Topic, data: bytes) -> None:
        self.sent = data

    def latest(self, topic: Topic) -> Sample | None:
        return self._latest.get(topic)

    def wait_newer(self, topic: Topic, seq: int, timeout_s: float) -> Sample | None:
        sample = self._latest.get(topic)
        return sample if sample is not None and sample.seq > seq else None

    def add_listener(self, topic: Topic, callback) -> None:
        raise TypeError("ReplayTransport has no listeners: the replay feeds the loop directly")

    def writers(self, topic: Topic) -> tuple[WriterInfo, ...]:
        return ()  # a replay has no wire: nobody else writes

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        pass


class RecordedCommand:
    """The command source's value as recorded, set before each tick."""

    def __init__(self):
        self.value = np.zeros(3)

    def command(self, t, remote) -> np.ndarray:
        return self.value


RETIRED_FIELDS = {"LoopConfig": ("hot_path",)}
"""Fields older recordings carry that no longer configure anything: `hot_path` chose between two
implementations that send the same bytes (the reference one now lives in `g1runtime.bench`)."""


INTRODUCED_FIELDS = {"LoopConfig.settle": {"exit_lean_rad": 0.0}}
"""Fields added since the first recordings, with the value that does what the loop did before them
(not today's default): a recording without `exit_lean_rad` held the seated default before damping."""


def _build(cls, data: dict, where: str):
    """A frozen config dataclass from its `dataclasses.asdict` form (nested configs included)."""
    base, kwargs = cls(), {}
    names = {f.name for f in dataclasses.fields(cls)}
    data = {k: v for k, v in data.items() if k not in RETIRED_FIELDS.get(where, ())}
    data = INTRODUCED_FIELDS.get(where, {}) | data
    unknown = sorted(set(data) - names)
    if unknown:
        raise RecordingError(
            f"the recorded {where} has fields this g1runtime does not know: {unknown}; "
            "replay with the release that recorded it"
        )
    for name, value in data.items():
        default = getattr(base, name)
        if dataclasses.is_dataclass(default):
            value = _build(type(default), value, f"{where}.{name}")
        elif isinstance(default, tuple):
            value = tuple(value)
        kwargs[name] = value
    return cls(**kwargs)


def loop_config_of(rec: Recording) -> LoopConfig:
    return _build(LoopConfig, rec.loop_config, "LoopConfig")


def recorded_policy(rec: Recording, workdir: Path) -> LoadedPolicy:
    """The policy that ran, from the recording's attachment and spec text (checked by sha256)."""
    data = rec.attachments.get(S.POLICY_ATTACHMENT)
    if data is None:
        raise RecordingError(
            f"'{rec.path}' holds no '{S.POLICY_ATTACHMENT}' attachment (cut before it was "
            "written?); pass the policy with --policy"
        )
    if hashlib.sha256(data).hexdigest() != rec.policy["sha256"]:
        raise RecordingError(
            f"'{rec.path}': the attached policy does not match its recorded sha256; the file is damaged"
        )
    onnx = workdir / "policy.onnx"
    onnx.write_bytes(data)
    if rec.policy.get("spec_text"):
        onnx.with_suffix(".toml").write_text(rec.policy["spec_text"])
    override = rec.policy.get("imu_source_override", "")
    policy = load_policy(onnx, imu_source=ImuSource(override) if override else None)
    spec = policy.spec
    loaded = (spec.ang_vel_source.value, spec.gravity_source.value)
    recorded = (rec.policy.get("ang_vel_source", loaded[0]), rec.policy.get("gravity_source", loaded[1]))
    if loaded != recorded:
        raise RecordingError(
            f"'{rec.path}': the recorded policy reloads with IMU sources {loaded} (ang_vel, gravity), "
            f"but ran with {recorded}; replay it with the g1runtime release that recorded it"
        )
    return policy


def is_recorded_policy(rec: Recording, path: Path) -> bool:
    return hashlib.sha256(path.read_bytes()).hexdigest() == rec.policy["sha256"]


@dataclass(frozen=True)
class Mismatch:
    """The first difference between the recording and its replay."""

    tick: int
    t: float
    what: str
    joint: str | None = None
    recorded: object = None
    replayed: object = None

    def __str__(self) -> str:
        where = f" joint {self.joint}" if self.joint else ""
        return (
            f"tick {self.tick} (t={self.t:.4f} s): {self.what}{where} differs: recorded {self.recorded!r}, "
            f"replayed {self.replayed!r}"
        )


@dataclass
class ReplayResult:
    mode: str
    """"recorded" (bit-exact check) or "other" (a different policy, open loop)."""
    ticks_recorded: int
    ticks_replayed: int = 0
    commands_compared: int = 0
    """Ticks whose LowCmd_ bytes were compared (the rest were dropped by the recorder)."""
    mismatch: Mismatch | None = None
    faults: list[tuple[int, str]] = field(default_factory=list)
    """(tick, kind) of every fault the replay raised."""
    recorded_faults: list[tuple[int, str]] = field(default_factory=list)
    interventions: list[tuple[int, float, tuple[int, int, int]]] = field(default_factory=list)
    """(tick, t, (joint_limit, effort, step)) where the replay's safety clamps changed targets."""
    joint_stats: dict[str, dict] = field(default_factory=dict)
    """"other": per joint, max and RMS |replayed - recorded target| (rad) and the tick of the max; and in
    how many policy ticks safety changed what the policy asked for, by at most how much (rad)."""
    first_state_difference: tuple[int, str, str] | None = None
    """"other": (tick, recorded, replayed) where the state machines first disagree."""

    @property
    def bit_exact(self) -> bool:
        return self.mode == "recorded" and self.mismatch is None and self.ticks_replayed == self.ticks_recorded


def _first_joint(a: np.ndarray, b: np.ndarray) -> int | None:
    diff = np.flatnonzero((a != b) & ~(np.isnan(a) & np.isnan(b)))
    return int(diff[0]) if diff.size else None


def _lowcmd_difference(recorded: bytes, replayed: bytes) -> tuple[str, str | None, object, object]:
    a, b = decode_lowcmd(recorded), decode_lowcmd(replayed)
    for name in ("q", "kp", "kd", "dq", "tau", "mode"):
        va, vb = a["motor_cmd"][name], b["motor_cmd"][name]
        j = _first_joint(va.astype(np.float64), vb.astype(np.float64))
        if j is not None:
            joint = JOINT_NAMES[j] if j < NUM_JOINTS else f"motor slot {j}"
            return f"LowCmd_ motor_cmd.{name}", joint, float(va[j]), float(vb[j])
    for name in ("mode_machine", "mode_pr", "crc"):
        if int(a[name]) != int(b[name]):
            return f"LowCmd_ {name}", None, int(a[name]), int(b[name])
    return "LowCmd_ bytes", None, recorded.hex(), replayed.hex()


class _Replayer:
    def __init__(
        self, rec: Recording, policy: LoadedPolicy, *, compare: bool, sink: Callable[[TickRecord], None] | None
    ):
        self.rec, self.compare, self.sink = rec, compare, sink
        self.ticks = rec.ticks
        if not self.ticks:
            raise RecordingError(f"'{rec.path}' holds no control ticks ({S.CH_TICK} is empty): nothing to replay")
        self.states, self.imus = rec.by_seq(Topic.LOWSTATE), rec.by_seq(Topic.SECONDARY_IMU)
        self.commands = rec.by_seq(Topic.LOWCMD)
        self.targets, self.machine = rec.by_tick(S.CH_TARGET), rec.by_tick(S.CH_STATE)
        self.recorded_faults: dict[int, list[str]] = {}
        for m in rec.channels.get(S.CH_FAULTS, []):
            self.recorded_faults.setdefault(m["tick"], []).append(m["kind"])
        self.transport, self.command = ReplayTransport(), RecordedCommand()
        self.last: TickRecord | None = None
        self.loop = ControlLoop(
            transport=self.transport,
            policy=policy,
            commands=self.command,
            config=loop_config_of(rec),
            hooks=(self._take,),
        )
        self.result = ReplayResult(
            mode="recorded" if compare else "other",
            ticks_recorded=len(self.ticks),
            recorded_faults=[(k, kind) for k, kinds in sorted(self.recorded_faults.items()) for kind in kinds],
        )
        self._sq = np.zeros(NUM_JOINTS)
        self._max = np.zeros(NUM_JOINTS)
        self._max_tick = np.zeros(NUM_JOINTS, dtype=int)
        self._clamped_ticks = np.zeros(NUM_JOINTS, dtype=int)
        self._clamped_max = np.zeros(NUM_JOINTS)

    def _take(self, record: TickRecord) -> None:
        self.last = record

    def _sample(self, table: dict[int, bytes], topic: Topic, seq: int, k: int) -> bytes:
        data = table.get(seq)
        if data is None:
            raise RecordingError(
                f"tick {k} used {topic.value} sample {seq}, which is not in the recording (dropped "
                f"by a full recorder queue, or cut off); the replay cannot go past tick {k - 1}"
            )
        return data

    def _prime(self) -> None:
        """What the loop held before its first tick: the sample in use, or one it replaced at once."""
        first = self.ticks[0]
        for topic, table, fresh, used, consumed in (
            (Topic.LOWSTATE, self.states, first["fresh"], first["measured_seq"], first["state_seq"]),
            (Topic.SECONDARY_IMU, self.imus, first["imu_fresh"], first["torso_seq"], first["imu_seq"]),
        ):
            if topic is Topic.SECONDARY_IMU and not self.loop.spec.needs_torso_imu:
                continue  # the loop did not wait for it: the first tick consumed it as it found it
            if used == 0:
                continue
            # A fresh first tick replaced what the loop started on: start on the newest recorded sample
            # before it (freshness is judged by the robot's tick, so the tick's own sample would be a repeat).
            earlier = [seq for seq in table if seq < consumed] if fresh else []
            data = self._sample(table, topic, max(earlier) if earlier else used, 0)
            self.transport.serve(topic, consumed - 1 if fresh else used, data)
        try:
            self.loop.start()
        except LoopError as exc:
            raise RecordingError(
                f"'{self.rec.path}': the loop would not start on the recorded first state: {exc}"
            ) from exc

    def run(self) -> ReplayResult:
        self._prime()
        for k, tick in enumerate(self.ticks):
            self.transport.serve(
                Topic.LOWSTATE, tick["state_seq"], self._sample(self.states, Topic.LOWSTATE, tick["state_seq"], k)
            )
            if tick["imu_seq"]:
                self.transport.serve(
                    Topic.SECONDARY_IMU,
                    tick["imu_seq"],
                    self._sample(self.imus, Topic.SECONDARY_IMU, tick["imu_seq"], k),
                )
            self.command.value = S.array_of(tick["wanted"]) if tick["wanted"] else np.zeros(3)
            for event, reason in tick["events"]:
                self.loop.events.put((Event(event), reason))
            self.last = None
            self.loop.step(tick["t"])
            if self.last is None:
                error = self.loop.error
                self._mismatch(
                    k,
                    tick,
                    "the tick",
                    recorded="a completed tick",
                    replayed=f"{type(error).__name__}: {error}" if error else "no tick",
                )
                break
            record = self.last
            self.result.ticks_replayed = k + 1
            self.result.faults += [(k, f.kind) for f in record.new_faults]
            if any(record.clamps):
                self.result.interventions.append((k, record.t, record.clamps))
            if self.sink is not None:
                self.sink(
                    dataclasses.replace(
                        record,
                        period_err_us=_num(tick["period_err_us"]),
                        compute_us=_num(tick["compute_us"]),
                        inference_us=_num(tick["inference_us"]),
                    )
                )
            if self.compare:
                if not self._check(k, tick, record):
                    break
            else:
                self._accumulate(k, tick, record)
        if not self.compare:
            self._finish_stats()
        return self.result

    def _mismatch(self, k: int, tick: dict, what: str, joint=None, recorded=None, replayed=None) -> None:
        self.result.mismatch = Mismatch(
            tick=k, t=tick["t"], what=what, joint=joint, recorded=recorded, replayed=replayed
        )

    def _check(self, k: int, tick: dict, r: TickRecord) -> bool:
        """Compare one tick; False (and `mismatch` set) at the first difference."""
        if r.fresh != tick["fresh"] or r.imu_fresh != tick["imu_fresh"]:
            self._mismatch(
                k, tick, "fresh state/IMU", recorded=(tick["fresh"], tick["imu_fresh"]), replayed=(r.fresh, r.imu_fresh)
            )
            return False
        recorded_state = self.machine.get(k, {}).get("state")
        if recorded_state is not None and recorded_state != r.state:
            self._mismatch(k, tick, "state-machine state", recorded=recorded_state, replayed=r.state)
            return False
        kinds = [f.kind for f in r.new_faults]
        if kinds != self.recorded_faults.get(k, []):
            self._mismatch(k, tick, "faults", recorded=self.recorded_faults.get(k, []), replayed=kinds)
            return False
        if k in self.targets:
            for name, rec_values, ours in zip(
                ("q_target", "kp", "kd"), targets_of(self.targets[k]), (r.q_target, r.kp, r.kd)
            ):
                values = np.asarray(ours, dtype=np.float64)
                j = _first_joint(rec_values, values)
                if j is not None:
                    self._mismatch(k, tick, name, JOINT_NAMES[j], float(rec_values[j]), float(values[j]))
                    return False
        data, sent = self.commands.get(tick["cmd_seq"]), self.transport.sent
        if data is not None and sent is not None:
            self.result.commands_compared += 1
            if data != sent:
                what, joint, a, b = _lowcmd_difference(data, sent)
                self._mismatch(k, tick, what, joint, a, b)
                return False
        return True

    def _accumulate(self, k: int, tick: dict, r: TickRecord) -> None:
        if k in self.targets:
            q_rec = targets_of(self.targets[k])[0]
            diff = np.abs(np.asarray(r.q_target, dtype=np.float64) - q_rec)
            diff = np.where(np.isfinite(diff), diff, np.inf)
            self._sq += np.where(np.isfinite(diff), diff * diff, 0.0)
            worse = diff > self._max
            self._max = np.where(worse, diff, self._max)
            self._max_tick = np.where(worse, k, self._max_tick)
        if r.action is not None:  # what the policy asked for vs what safety let through
            asked = self.loop.spec.motor_targets(r.action, self.loop.sm.progress(r.t))
            changed = np.abs(asked - np.asarray(r.q_target, dtype=np.float64))
            self._clamped_ticks += changed > 0
            self._clamped_max = np.maximum(self._clamped_max, changed)
        recorded_state = self.machine.get(k, {}).get("state")
        if self.result.first_state_difference is None and recorded_state not in (None, r.state):
            self.result.first_state_difference = (k, recorded_state, r.state)

    def _finish_stats(self) -> None:
        n = max(self.result.ticks_replayed, 1)
        self.result.joint_stats = {
            JOINT_NAMES[j]: {
                "max_abs_rad": float(self._max[j]),
                "rms_rad": float(np.sqrt(self._sq[j] / n)),
                "tick_of_max": int(self._max_tick[j]),
                "safety_ticks": int(self._clamped_ticks[j]),
                "safety_max_rad": float(self._clamped_max[j]),
            }
            for j in range(NUM_JOINTS)
        }


def _num(value) -> float:
    return float(value)


def replay(
    rec: Recording,
    *,
    policy_path: Path | None = None,
    spec_path: Path | None = None,
    imu_source: ImuSource | None = None,
    sink: Callable[[TickRecord], None] | None = None,
) -> ReplayResult:
    """Replay `rec` with its own policy (None, or a file with the recorded sha256) or another one
    (loaded with `spec_path` and `imu_source` as g1run would)."""
    with tempfile.TemporaryDirectory(prefix="g1replay-") as tmp:
        if policy_path is None or (spec_path is None and imu_source is None and is_recorded_policy(rec, policy_path)):
            return _Replayer(rec, recorded_policy(rec, Path(tmp)), compare=True, sink=sink).run()
        policy = load_policy(policy_path, spec_path, imu_source=imu_source)
        return _Replayer(rec, policy, compare=False, sink=sink).run()
