"""The C kernels (`_kernel.c`, built by the install) or None: the one place that decides.

A source tree without the build still runs: each caller (hot_path, plausibility, safety) then
takes its numpy steps, which give the same numbers (tests/test_native.py).
"""

from __future__ import annotations

from types import ModuleType

kernel: ModuleType | None
try:
    from g1runtime.runtime import _kernel as kernel
except ImportError:  # a source tree without the built extension
    kernel = None
