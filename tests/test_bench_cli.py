"""`g1bench SECTION` reaches each benchmark module (the numbers themselves are never asserted)."""

from __future__ import annotations

import importlib

import pytest

from g1runtime.bench.suite import SECTIONS, main


@pytest.mark.parametrize("section", SECTIONS)
def test_each_section_is_a_module_with_its_own_options(section, capsys):
    assert callable(importlib.import_module(f"g1runtime.bench.{section}").main)
    with pytest.raises(SystemExit) as done:
        main([section, "--help"])
    assert done.value.code == 0
    assert f"usage: g1bench {section}" in capsys.readouterr().out


def test_an_unknown_section_is_named_with_the_known_ones(capsys):
    with pytest.raises(SystemExit) as done:
        main(["nonsense"])
    assert done.value.code == 2
    assert ("unknown section 'nonsense'; expected one of codec, sim, mirror, transport, telemetry, train, hotpath, "
            "or options "
            "only for the default set") in capsys.readouterr().err
