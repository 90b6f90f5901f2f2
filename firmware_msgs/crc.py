"""Unitree's CRC-32 of LowCmd_ and LowState_.

The robot drops a LowCmd_ whose `crc` is wrong, so this must match the SDK bit for bit
(`../shared/facts/unitree_dds.md` §1.3). The CRC is *not* over the DDS bytes: it runs over the
message's C-struct image (little endian, natural alignment, padding zero), read as uint32 words,
the last word (the crc field itself) left out. Each word is fed most-significant bit first into a
CRC-32 with polynomial 0x04C11DB7, init 0xFFFFFFFF, no reflection, no final XOR.

That is CRC-32/MPEG-2 over the words' big-endian bytes. We compute it with `zlib.crc32` (the
reflected CRC-32 in C): feeding each word bit-reversed gives the reflected register, so
    crc = ~bitrev32(zlib.crc32(bitrev32(w) for w in words)).
`crc_of_image` is the C table loop of `firmware_msgs._wire` when that extension is built (the
editable install builds it), else the zlib form `crc_of_image_zlib`; `reference_crc` is the plain
bit-serial definition, kept for tests.
"""

from __future__ import annotations

import zlib

import numpy as np

from firmware_msgs.layout import layout_of
from firmware_msgs.unitree_hg import LowCmd_, LowState_

_POLY = 0x04C11DB7

_REV8 = np.array([int(f"{b:08b}"[::-1], 2) for b in range(256)], dtype=np.uint8)


_REV8_BYTES = bytes(_REV8)


def _bitrev32(x: int) -> int:
    # bytes swapped, then each byte's bits reversed (no string formatting: this runs every tick)
    return int.from_bytes(x.to_bytes(4, "little").translate(_REV8_BYTES), "big")


try:
    from firmware_msgs import _wire
except ImportError:  # a source tree without the built extension: the zlib form below
    _wire = None  # type: ignore[assignment]


def crc_of_image_zlib(image: np.ndarray) -> int:
    """CRC of a C image given as a (4·n,) uint8 array whose last word is the crc field."""
    # bitrev32 of each word = its bytes swapped, then each byte bit-reversed; `bytes.translate`
    # is the fastest byte-table lookup here (~1 µs for LowState_, numpy's take ~3 µs).
    swapped = image[:-4].view("<u4").byteswap()
    fed = swapped.tobytes().translate(_REV8_BYTES)
    return (~_bitrev32(zlib.crc32(fed))) & 0xFFFFFFFF


crc_of_image = _wire.crc if _wire is not None else crc_of_image_zlib
"""CRC of a contiguous C image ((4·n,) uint8, the last word the crc field): native, or the zlib form."""


def reference_crc(words: list[int]) -> int:
    """The bit-serial definition over the uint32 words (crc word already excluded)."""
    crc = 0xFFFFFFFF
    for word in words:
        for bit in range(31, -1, -1):
            top = (crc >> 31) & 1
            crc = (crc << 1) & 0xFFFFFFFF
            if top ^ ((word >> bit) & 1):
                crc ^= _POLY
    return crc


def image_of(sample: LowCmd_ | LowState_) -> np.ndarray:
    """The zero-padded C image of a typed sample, as a (sizeof,) uint8 array."""
    if not isinstance(sample, (LowCmd_, LowState_)):
        raise TypeError(f"Unitree's CRC is defined for LowCmd_ and LowState_, not {type(sample).__name__}")
    framed = np.frombuffer(sample.serialize(), dtype=np.uint8)
    cls: type = type(sample)
    return framed[layout_of(cls).c_from_cdr]


def compute(sample: LowCmd_ | LowState_) -> int:
    """The CRC that a LowCmd_/LowState_ must carry in its `crc` field."""
    return crc_of_image(image_of(sample))


def verify(sample: LowCmd_ | LowState_) -> bool:
    """True when the sample's `crc` field equals its computed CRC."""
    return compute(sample) == sample.crc
