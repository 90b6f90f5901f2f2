"""Codec benchmark: fast numpy codec vs cyclonedds' generic IdlStruct path, CRC included both ways.

Run: `g1bench codec` (also part of `g1bench`).
"""

from __future__ import annotations

import numpy as np

from firmware_msgs import crc
from firmware_msgs import unitree_hg as hg
from firmware_msgs.codec import LOWSTATE, LowCmdBuffer, LowCmdEncoder, LowStateDecoder, decode_lowstate
from g1runtime.bench.timing import per_call_us
from g1runtime.commandline.options import CliParser


def _sample_arrays(rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {k: rng.normal(size=29).astype(np.float32) for k in ("q", "dq", "tau", "kp", "kd")}


def run() -> dict[str, dict[str, float]]:
    """Per-call µs of LowCmd_ encode+CRC and LowState_ decode+CRC check, fast and generic."""
    rng = np.random.default_rng(0)
    arrays = _sample_arrays(rng)
    encoder = LowCmdEncoder()

    def fast_encode():
        return encoder.encode(**arrays, mode=1, mode_machine=5)

    def generic_encode():
        cmd = hg.LowCmd_(mode_machine=5)
        for i in range(29):
            m = cmd.motor_cmd[i]
            m.mode = 1
            m.q, m.dq, m.tau, m.kp, m.kd = (float(arrays[k][i]) for k in ("q", "dq", "tau", "kp", "kd"))
        cmd.crc = crc.compute(cmd)
        return cmd.serialize()

    if fast_encode() != generic_encode():
        raise RuntimeError("fast and generic LowCmd_ bytes differ")

    state = LOWSTATE.new()
    state["motor_state"]["q"] = rng.normal(size=35)
    state["imu_state"]["quaternion"] = (1, 0, 0, 0)
    state_bytes = LOWSTATE.encode(state)

    def fast_decode():
        rec = decode_lowstate(state_bytes)
        if not rec.crc_ok:
            raise RuntimeError("bad crc")
        return rec

    def generic_decode():
        sample = hg.LowState_.deserialize(state_bytes)
        if not crc.verify(sample):
            raise RuntimeError("bad crc")
        return sample

    buffer = LowCmdBuffer(29)
    decoder = LowStateDecoder()

    def in_place_encode():
        for k in ("q", "dq", "tau", "kp", "kd"):
            np.copyto(getattr(buffer, k), arrays[k])
        return buffer.encode(mode_machine=5)

    def in_place_decode():
        if not decoder.decode(state_bytes):
            raise RuntimeError("bad crc")
        decoder.commit()

    if in_place_encode() != fast_encode():
        raise RuntimeError("in-place and fast LowCmd_ bytes differ")

    return {
        "lowcmd_encode_crc_in_place": per_call_us(in_place_encode),
        "lowstate_decode_crc_in_place": per_call_us(in_place_decode),
        "lowcmd_encode_crc_fast": per_call_us(fast_encode),
        "lowcmd_encode_crc_idlstruct": per_call_us(generic_encode, calls=100, batches=7),
        "lowstate_decode_crc_fast": per_call_us(fast_decode),
        "lowstate_decode_crc_idlstruct": per_call_us(generic_decode, calls=100, batches=7),
    }


def report(results: dict[str, dict[str, float]]) -> str:
    enc_f, enc_g = results["lowcmd_encode_crc_fast"], results["lowcmd_encode_crc_idlstruct"]
    dec_f, dec_g = results["lowstate_decode_crc_fast"], results["lowstate_decode_crc_idlstruct"]
    lines = [
        "codec (µs per call, median of batch means; best in brackets)",
        f"{'':28}{'fast (numpy)':>18}{'IdlStruct':>18}{'speed-up':>10}",
        f"{'LowCmd_ encode + CRC':28}{enc_f['median']:>10.1f} [{enc_f['best']:5.1f}]"
        f"{enc_g['median']:>10.1f} [{enc_g['best']:5.1f}]{enc_g['median'] / enc_f['median']:>9.1f}x",
        f"{'LowState_ decode + CRC':28}{dec_f['median']:>10.1f} [{dec_f['best']:5.1f}]"
        f"{dec_g['median']:>10.1f} [{dec_g['best']:5.1f}]{dec_g['median'] / dec_f['median']:>9.1f}x",
        "goal: fast ≤ 30 µs each and ≥ 10x the IdlStruct path",
    ]
    if "lowcmd_encode_crc_in_place" in results:
        enc_i, dec_i = results["lowcmd_encode_crc_in_place"], results["lowstate_decode_crc_in_place"]
        lines.append(
            f"in place (the lean hot path: reused images, no per-call arrays): LowCmd_ encode + CRC "
            f"{enc_i['median']:.1f} [{enc_i['best']:.1f}], LowState_ decode + CRC + commit "
            f"{dec_i['median']:.1f} [{dec_i['best']:.1f}]"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:

    CliParser(prog="g1bench codec", description=__doc__.splitlines()[0]).parse_args(argv)
    print(report(run()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
