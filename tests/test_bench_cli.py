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
    assert (
        "unknown section 'nonsense'; expected one of codec, sim, mirror, transport, telemetry, train, hotpath, "
        "or options "
        "only for the default set"
    ) in capsys.readouterr().err


def test_train_section_compares_the_issue_19_reference_with_todays_trainer(tmp_path, capsys):
    """A tiny `g1bench train`: both modes measured, the reference on rsl_rl's own update, and each
    iteration split into collect and learn seconds."""
    pytest.importorskip("rsl_rl")
    import json

    from g1runtime.bench import train as bench_train
    from g1runtime.train.config import PpoConfig

    ref, new = bench_train._ppo_config(PpoConfig(), "reference"), bench_train._ppo_config(PpoConfig(), "batched")
    assert ref.symmetry and new.symmetry
    assert (ref.single_pass_mirror_loss, ref.mirrored_old_log_prob) == (False, False)
    assert (new.single_pass_mirror_loss, new.mirrored_old_log_prob) == (True, False)

    out = tmp_path / "train.json"
    assert (
        bench_train.main(
            ["--envs", "4", "--threads", "1", "--steps", "2", "--repeats", "1", "--iterations", "1", "--json", str(out)]
        )
        == 0
    )
    result = json.loads(out.read_text())
    for mode in bench_train.MODES:
        assert result["env_steps_per_s"][mode]["median"] > 0
        assert result["trainer_steps_per_s"][mode]["median"] > 0
        assert all(result["trainer_iteration_split_s"][mode][k] > 0 for k in ("collect_s", "learn_s"))
    assert "collect + learn" in capsys.readouterr().out
