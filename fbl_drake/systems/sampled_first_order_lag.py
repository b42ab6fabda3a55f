"""A first-order lag as a discrete block at a discrete plant's step, for a held input."""

from __future__ import annotations

import math

import numpy as np
from pydrake.symbolic import MakeVectorVariable, Variable
from pydrake.systems.framework import Context
from pydrake.systems.primitives import SymbolicVectorSystem

from fbl_drake import checks


class SampledFirstOrderLag(SymbolicVectorSystem):
    """tau' = (u - tau) / T per channel, stepped every h in front of a discrete plant of step h.

    Drake runs all discrete updates due at one instant on the state before any of them: a
    plant stepping at t_n reads a held input (a ``ZeroOrderHold`` updated at t_n too) as it
    was over the step just ended, [t_{n-1}, t_n). A command that changes at t_n reaches such
    a plant one step late. This block is written for that reading:

    - its state holds tau(t_{n-1}); at t_n it reads the command u of [t_{n-1}, t_n) and has
      tau(t_n) = a tau(t_{n-1}) + (1 - a) u exactly (a = exp(-h / T));
    - its output over [t_n, t_{n+1}) is the mean of tau over that step if u goes on
      (tau(t_n) + beta (u - tau(t_n)), beta = 1 - (T / h)(1 - a)), plus what the previous
      step's output fell short of that step's true mean, which is known now that its
      command is: the torque impulse delivered by every step is the exact lag's of the
      step before, so a command held for several steps delivers its own impulse, one step
      late within the hold and exact at its end.

    With T = 0 (no lag) the output is the command of the step just ended plus the previous
    step's shortfall (a one-step-late sampler that keeps the impulse). The first step after
    :meth:`SetOutput` outputs the set torque (the command before it is unknown), and the
    second makes up the difference. C++ throughout (a ``SymbolicVectorSystem``).

    State: (tau(t_{n-1}), the previous step's assumed mean, started flag), size 2m + 1.

    Ports (a ``SymbolicVectorSystem``'s names):
        u0 (input): the held command, size m.
        y0 (output): the torque over the coming step, size m.

    Args:
        time_constant: T, s (>= 0; 0: no lag).
        time_step: h, s (> 0): the plant's step; the input must change only at multiples
            of it.
        size: m, the number of channels.

    Raises:
        ValueError: if ``time_constant`` is negative or not finite, ``time_step`` not
            finite and > 0, or ``size`` < 1.
    """

    def __init__(self, time_constant: float, time_step: float, size: int):
        time_constant = checks.non_negative("time_constant", time_constant, "s")
        time_step = checks.positive("time_step", time_step, "s")
        m = checks.integer("size", size)
        a = math.exp(-time_step / time_constant) if time_constant > 0 else 0.0
        beta = 1.0 - (time_constant / time_step) * (1.0 - a)
        previous = MakeVectorVariable(m, "tau_previous")
        assumed_before = MakeVectorVariable(m, "assumed_previous")
        started = Variable("started")
        u = MakeVectorVariable(m, "u")
        now, assumed, output = [], [], []
        for i in range(m):  # per channel (numpy's object arithmetic on Variables warns)
            tau = previous[i] + started * (1.0 - a) * (u[i] - previous[i])
            mean = tau + started * beta * (u[i] - tau)
            shortfall = started * (previous[i] + beta * (u[i] - previous[i]) - assumed_before[i])
            now.append(tau)
            assumed.append(mean)
            output.append(mean + shortfall)
        super().__init__(
            state=np.concatenate([previous, assumed_before, [started]]),
            input=u,
            dynamics=np.array([*now, *assumed, started * 0.0 + 1.0]),
            output=np.array(output),
            time_period=time_step,
        )
        self.time_constant, self.time_step, self._m = time_constant, time_step, m
        self.set_name("sampled_first_order_lag")

    def SetOutput(self, context: Context, torque: np.ndarray) -> None:
        """Start from ``torque`` (size m): tau at the first step, and its output then."""
        torque = np.asarray(torque, float)
        context.SetDiscreteState(np.concatenate([torque, torque, [0.0]]))
