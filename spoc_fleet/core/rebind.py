"""One function's own code under other global names: how one source serves several runtimes.

The batch episode compiles core's plain-Python kernels with their callees compiled too (`episode.compile_kernel`),
the numpy API runs a scalar kernel with numpy's `exp` (`behaviour._on_arrays`), and the EA runs DEAP's operators
on a generator of the breeding thread (`evolution.operators`). Each is the same function with some globals
replaced, never a second copy of its formula.
"""

from __future__ import annotations

import types


def rebound(fn, **names):
    """A copy of `fn` (same code, defaults, closure, name) that looks up `names` instead of its module's globals."""
    clone = types.FunctionType(fn.__code__, dict(fn.__globals__, **names), fn.__name__, fn.__defaults__,
                               fn.__closure__)
    clone.__module__, clone.__qualname__, clone.__doc__ = fn.__module__, fn.__qualname__, fn.__doc__
    return clone
