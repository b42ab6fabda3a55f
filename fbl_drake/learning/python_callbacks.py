"""Which Python functions a Simulator calls back into, and when: :class:`PythonCallbacks`."""

from __future__ import annotations

import sys
from collections import Counter
from types import FrameType
from typing import Any

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Context

#: The Simulator methods whose callbacks are counted (the built-in functions a profiler
#: sees called): where a rollout runs Drake's loop.
_SIMULATOR_CALLS = (Simulator.Initialize.__func__, Simulator.AdvanceTo.__func__)


class PythonCallbacks:
    """Records every Python function that C code enters while a ``Simulator``
    initializes or advances (each Calc of a Python LeafSystem, whether Drake's loop or a
    Python block's own ``Eval`` asked for it; the Python functions that Calc calls are
    not counted again), with the time of ``context`` when it is entered; a context
    manager around the code to watch (this thread's, through ``sys.setprofile``).

    Used on a rollout worker, it shows what Python a rollout's inner loop runs: the
    functions and, with :meth:`between_samples`, whether any runs at a time other than a
    sample time t_k = k dt (between the holds).

    Args:
        context: the root Context of the simulated diagram (a worker's reused one).
    """

    def __init__(self, context: Context):
        self._context = context
        self._simulating = 0  # Simulator calls under way
        self._c_callers: list[FrameType] = []  # frames in a call of C code, innermost last
        self.records: list[tuple[str, float]] = []
        self._previous = None

    def __enter__(self) -> PythonCallbacks:
        self._previous = sys.getprofile()
        sys.setprofile(self._profile)
        return self

    def __exit__(self, *exc_info) -> None:
        sys.setprofile(self._previous)

    def _profile(self, frame: FrameType, event: str, arg: Any) -> None:
        if event == "c_call":
            self._simulating += any(arg is call for call in _SIMULATOR_CALLS)
            if self._simulating:
                self._c_callers.append(frame)
        elif event in ("c_return", "c_exception"):
            if self._simulating:
                self._c_callers.pop()
                self._simulating -= any(arg is call for call in _SIMULATOR_CALLS)
        elif event == "call" and self._c_callers and frame.f_back is self._c_callers[-1]:
            self.records.append((frame.f_code.co_qualname, self._context.get_time()))

    def counts(self) -> Counter:
        """The number of calls of each function, by qualified name."""
        return Counter(name for name, _ in self.records)

    def between_samples(self, dt: float, tolerance: float = 1e-9) -> int:
        """How many calls came at a time that is no sample time k ``dt`` (within
        ``tolerance`` dt)."""
        times = np.array([t for _, t in self.records]) / dt
        return int(np.sum(np.abs(times - np.round(times)) > tolerance))
