"""The IdlStructs match the IDL contract text field by field, and carry the DDS type names."""

from __future__ import annotations

import re
import typing
from pathlib import Path

import pytest
from cyclonedds.idl import IdlStruct
from cyclonedds.idl import types as idl_types

from firmware_msgs import unitree_api, unitree_hg

IDL_DIR = Path(unitree_hg.__file__).parent / "idl"

_IDL_TO_PY = {"float": "float32", "double": "float64", "boolean": "bool", "string": "str"}


def parse_idl(path: Path) -> dict[str, list[tuple[str, str, int]]]:
    """{struct: [(field, type, array_len or 0)]} of a simple IDL file (comments stripped)."""
    text = re.sub(r"//[^\n]*", "", path.read_text())
    structs = {}
    for name, body in re.findall(r"@final\s+struct\s+(\w+)\s*\{(.*?)\};", text, re.S):
        fields = []
        for decl in filter(None, (d.strip() for d in body.split(";"))):
            m = re.fullmatch(r"(sequence<\w+>|\w+)\s+(\w+)(?:\[(\d+)\])?", decl)
            assert m, f"cannot parse '{decl}' in {name}"
            fields.append((m.group(2), _IDL_TO_PY.get(m.group(1), m.group(1)), int(m.group(3) or 0)))
        structs[name] = fields
    return structs


def describe(hint) -> tuple[str, int]:
    if isinstance(hint, type) and issubclass(hint, IdlStruct):
        return hint.__name__, 0
    if hint is bool:
        return "bool", 0
    if hint is str:
        return "str", 0
    base, meta = typing.get_args(hint)[:2]
    if isinstance(meta, str):
        return meta, 0
    if isinstance(meta, idl_types.array):
        inner, _ = describe(meta.subtype)
        return inner, meta.length
    if isinstance(meta, idl_types.sequence):
        inner, _ = describe(meta.subtype)
        return f"sequence<{inner}>", 0
    raise AssertionError(f"unexpected annotation {hint}")


def fields_of(cls) -> list[tuple[str, str, int]]:
    hints = typing.get_type_hints(cls, include_extras=True)
    return [(name, *describe(h)) for name, h in hints.items() if not name.startswith("_")]


@pytest.mark.parametrize(
    "module, idl_file, namespace",
    [
        (unitree_hg, "unitree_hg.idl", "unitree_hg::msg::dds_"),
        (unitree_api, "unitree_api.idl", "unitree_api::msg::dds_"),
    ],
)
def test_types_match_idl_contract(module, idl_file, namespace):
    contract = parse_idl(IDL_DIR / idl_file)
    assert sorted(contract) == sorted(cls.__name__ for cls in module.ALL_TYPES)
    for cls in module.ALL_TYPES:
        assert fields_of(cls) == contract[cls.__name__], cls.__name__
        assert cls.__idl__.idl_transformed_typename == f"{namespace}::{cls.__name__}"
        assert cls.__idl_annotations__.get("extensibility") == "final"


def test_motor_arrays_have_35_slots():
    assert len(unitree_hg.LowCmd_().motor_cmd) == 35
    assert len(unitree_hg.LowState_().motor_state) == 35
    contract = parse_idl(IDL_DIR / "unitree_hg.idl")
    assert ("motor_cmd", "MotorCmd_", 35) in contract["LowCmd_"]


@pytest.mark.parametrize(
    "cls, size",
    [(unitree_hg.LowCmd_, 1004), (unitree_hg.LowState_, 2092), (unitree_hg.BmsState_, 168), (unitree_hg.IMUState_, 58)],
)
def test_serialized_sizes(cls, size):
    assert len(cls().serialize()) == size
