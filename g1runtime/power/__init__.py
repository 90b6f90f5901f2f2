"""Battery-side power: `record` BmsState_ samples to CSV, `analysis` compares postures (the paper's appendix)."""

from g1runtime.power.analysis import *  # noqa: F401,F403
from g1runtime.power.analysis import __all__ as _analysis_all
from g1runtime.power.record import *  # noqa: F401,F403
from g1runtime.power.record import __all__ as _record_all

__all__ = [*_record_all, *_analysis_all]
