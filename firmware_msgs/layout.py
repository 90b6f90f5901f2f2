"""Byte layouts of fixed-size IdlStructs: the C-struct image and the XCDR1 wire body.

Unitree's CRC runs over the *C image* of a message (natural alignment, zero padding), while DDS
carries the *XCDR1 body* (alignment relative to the body start, no trailing struct padding). The
two hold the same primitive bytes at different offsets. This module derives both layouts from the
IdlStruct annotations themselves, so the fast codec can never drift from the typed definitions:

- `c_dtype`: a numpy structured dtype with explicit offsets, whose itemsize is `sizeof` in C;
- `c_from_cdr` / `cdr_from_c`: byte-gather indices mapping one image onto the other, so a whole
  message converts with a single `np.take`.

Only fixed-size structs (primitives, fixed arrays, nested structs) have a layout here; types with
strings or sequences (the RPC types) go through cyclonedds' own serializer.
"""

from __future__ import annotations

import typing
from dataclasses import dataclass
from functools import cache

import numpy as np
from cyclonedds.idl import IdlStruct
from cyclonedds.idl import types as idl_types

CDR_HEADER = b"\x00\x01\x00\x00"
"""Encapsulation header of an XCDR1 little-endian sample (what Unitree's SDK sends)."""

_PRIMITIVES: dict[str, str] = {
    "uint8": "u1",
    "int8": "i1",
    "uint16": "<u2",
    "int16": "<i2",
    "uint32": "<u4",
    "int32": "<i4",
    "uint64": "<u8",
    "int64": "<i8",
    "float32": "<f4",
    "float64": "<f8",
}


def _align_up(offset: int, alignment: int) -> int:
    return (offset + alignment - 1) // alignment * alignment


def _member_kind(hint) -> tuple[str, object, int]:
    """Classify an annotation as ('prim', numpy format, n) or ('struct', class, n); n=0 is scalar."""
    if isinstance(hint, type) and issubclass(hint, IdlStruct):
        return "struct", hint, 0
    if typing.get_origin(hint) is typing.Annotated:
        base, meta = typing.get_args(hint)[:2]
        if isinstance(meta, str) and meta in _PRIMITIVES:
            return "prim", _PRIMITIVES[meta], 0
        if isinstance(meta, idl_types.array):
            kind, inner, n_inner = _member_kind(meta.subtype)
            if n_inner:
                raise TypeError(f"nested arrays are not supported ({hint})")
            return kind, inner, meta.length
    if hint is bool:
        return "prim", "u1", 0
    raise TypeError(f"{hint!r} is not a fixed-size IDL member; no byte layout for it")


def _members(cls: type) -> list[tuple[str, tuple[str, typing.Any, int]]]:
    hints = typing.get_type_hints(cls, include_extras=True)
    return [(name, _member_kind(hint)) for name, hint in hints.items() if not name.startswith("_")]


@cache
def _c_struct(cls: type) -> tuple[np.dtype, int]:
    """(C dtype, C alignment) of an IdlStruct."""
    names, formats, offsets = [], [], []
    offset, struct_align = 0, 1
    for name, (kind, inner, n) in _members(cls):
        if kind == "prim":
            dt = np.dtype(inner)
            align = dt.itemsize
        else:
            dt, align = _c_struct(inner)
        offset = _align_up(offset, align)
        names.append(name)
        formats.append((dt, (n,)) if n else dt)
        offsets.append(offset)
        offset += dt.itemsize * max(n, 1)
        struct_align = max(struct_align, align)
    itemsize = _align_up(offset, struct_align)
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": itemsize})
    return dtype, struct_align


def _cdr_leaves(cls: type, c_base: int, cdr_pos: int, out: list[tuple[int, int, int]]) -> int:
    """Append (c_offset, cdr_offset, nbytes) for each primitive run of `cls`; return the CDR end."""
    dtype, _ = _c_struct(cls)
    fields: typing.Mapping[str, tuple] = dtype.fields or {}
    for name, (kind, inner, n) in _members(cls):
        c_off = c_base + fields[name][1]
        if kind == "prim":
            size = np.dtype(inner).itemsize
            cdr_pos = _align_up(cdr_pos, min(size, 8))  # XCDR1 aligns 8-byte types to 8
            out.append((c_off, cdr_pos, size * max(n, 1)))
            cdr_pos += size * max(n, 1)
        else:
            sub_size = _c_struct(inner)[0].itemsize
            for i in range(max(n, 1)):
                cdr_pos = _cdr_leaves(inner, c_off + i * sub_size, cdr_pos, out)
    return cdr_pos


@dataclass(frozen=True)
class Layout:
    """Both byte images of one fixed-size IdlStruct and the gathers between them."""

    type_name: str
    c_dtype: np.dtype
    cdr_size: int
    """Body size in bytes, without the 4-byte encapsulation header."""
    c_from_cdr: np.ndarray
    """(c_size,) int: index into the *framed* sample (header + body) for each C byte; padding -> 0."""
    framed_from_c: np.ndarray
    """(4 + cdr_size,) int: index into C image + b'\\x00\\x01' for each framed byte."""

    @property
    def c_size(self) -> int:
        return self.c_dtype.itemsize

    @property
    def framed_size(self) -> int:
        return len(CDR_HEADER) + self.cdr_size


@cache
def layout_of(cls: type) -> Layout:
    """The layout of a fixed-size IdlStruct class (cached)."""
    c_dtype, _ = _c_struct(cls)
    leaves: list[tuple[int, int, int]] = []
    cdr_size = _cdr_leaves(cls, 0, 0, leaves)
    hdr = len(CDR_HEADER)
    # Decoding: C padding reads framed byte 0, which a validated header guarantees is 0x00.
    c_from_cdr = np.zeros(c_dtype.itemsize, dtype=np.intp)
    # Encoding: the source is the C image followed by the two constant bytes 0x00, 0x01.
    zero, one = c_dtype.itemsize, c_dtype.itemsize + 1
    framed_from_c = np.full(hdr + cdr_size, zero, dtype=np.intp)
    framed_from_c[1] = one
    for c_off, cdr_off, nbytes in leaves:
        c_from_cdr[c_off : c_off + nbytes] = np.arange(hdr + cdr_off, hdr + cdr_off + nbytes)
        framed_from_c[hdr + cdr_off : hdr + cdr_off + nbytes] = np.arange(c_off, c_off + nbytes)
    type_name = cls.__idl__.idl_transformed_typename  # type: ignore[attr-defined]  # set by cyclonedds on IdlStructs
    return Layout(type_name, c_dtype, cdr_size, c_from_cdr, framed_from_c)
