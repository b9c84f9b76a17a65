"""The compiled kernels (:mod:`fusion._kernels`), loaded on first use.

Importing numba and loading the kernels from its cache costs about half a second (compiling them,
the first time on a machine, ~20 s): a command that never runs a filter or projects a point (rig
checks, inspection, the CLI's help) should not pay it, so nothing imports :mod:`fusion._kernels`
at module level but this accessor. Set ``NUMBA_DISABLE_JIT=1`` to run the same kernels as plain
Python (the readable reference the equivalence tests use).
"""
from __future__ import annotations

from types import ModuleType

_kernels: ModuleType | None = None


def kernels() -> ModuleType:
    """:mod:`fusion._kernels`, imported and warmed up (every kernel loaded) on the first call."""
    global _kernels
    if _kernels is None:
        from fusion import _kernels as k  # lazy on purpose: see the module docstring

        k.warm_up()
        _kernels = k
    return _kernels


def warm_up() -> bool:
    """Load (or compile, once per machine) the kernels now, outside any timed section."""
    kernels()
    return True
