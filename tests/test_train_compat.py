"""rsl-rl-lib outside the supported range is refused with the range named, not a TypeError."""

from __future__ import annotations

import tomllib

import pytest
from packaging.requirements import Requirement

from g1runtime.train.compat import RSL_RL_SUPPORTED, UnsupportedRslRl, check_rsl_rl
from tools import lockfile


def test_installed_rsl_rl_is_supported():
    assert RSL_RL_SUPPORTED.contains(check_rsl_rl())


@pytest.mark.parametrize("version", ["5.4.0", "5.6.0", "6.0.0"])
def test_unsupported_rsl_rl_names_the_range(version):
    with pytest.raises(UnsupportedRslRl, match=r"supports rsl-rl-lib.*5\.5.*5\.6"):
        check_rsl_rl(version)


def test_supported_range_is_the_train_extras_range():
    extras = tomllib.loads(lockfile.PYPROJECT.read_text())["project"]["optional-dependencies"]["train"]
    (rsl,) = [Requirement(r) for r in extras if Requirement(r).name == "rsl-rl-lib"]
    assert rsl.specifier == RSL_RL_SUPPORTED
