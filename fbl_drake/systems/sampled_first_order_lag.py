"""A first-order lag as a discrete block at a discrete plant's step, for a held input."""

from __future__ import annotations

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, Diagram, DiagramBuilder, InputPortIndex
from pydrake.systems.primitives import (
    ConstantValueSource,
    ConstantVectorSource,
    LinearSystem,
    PortSwitch,
    ZeroOrderHold,
)

from fbl_drake import checks

#: The gate's period (s): it opens once, one step after the start, and never closes.
_ONCE = 1e12


def LagMatrices(
    time_constant: float, time_step: float, size: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C, D) of the lag's discrete LinearSystem on z = (tau(t_{n-1}), the previous
    step's assumed mean), input u (the command of [t_{n-1}, t_n)), output the torque of
    the coming step (see :class:`SampledFirstOrderLag`)."""
    a = math.exp(-time_step / time_constant) if time_constant > 0 else 0.0
    beta = 1.0 - (time_constant / time_step) * (1.0 - a)  # mean of 1 - e^(-t/T) over a step
    eye, zero = np.eye(size), np.zeros((size, size))
    # tau(t_n) = a tau + (1 - a) u; mean = (1 - beta) tau(t_n) + beta u;
    # output = mean + ((1 - beta) tau + beta u - previous mean): the previous step's shortfall.
    mean_tau, mean_u = (1.0 - beta) * a, (1.0 - beta) * (1.0 - a) + beta
    A = np.block([[a * eye, zero], [mean_tau * eye, zero]])
    B = np.vstack([(1.0 - a) * eye, mean_u * eye])
    C = np.hstack([(mean_tau + 1.0 - beta) * eye, -eye])
    D = (mean_u + beta) * eye
    return A, B, C, D


class SampledFirstOrderLag(Diagram):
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
    step's shortfall: a one-step-late sampler that keeps the impulse. The first step after
    :meth:`SetOutput` outputs the set torque (the command before it is unknown; a
    ``PortSwitch`` feeds the set torque for one step, then the command), and the second
    makes up the difference. Drake primitives throughout (:func:`LagMatrices` in a discrete
    ``LinearSystem``), so no Python runs per step.

    Ports:
        u (input): the held command, size m.
        y (output): the torque over the coming step, size m.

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
        super().__init__()
        self.time_constant = checks.non_negative("time_constant", time_constant, "s")
        self.time_step = checks.positive("time_step", time_step, "s")
        m = checks.integer("size", size)
        builder = DiagramBuilder()
        self._start = builder.AddNamedSystem("start_torque", ConstantVectorSource(np.zeros(m)))
        switch = builder.AddNamedSystem("first_step", PortSwitch(m))
        start_port, command_port = switch.DeclareInputPort("start"), switch.DeclareInputPort("u")
        opened = builder.AddNamedSystem(
            "command", ConstantValueSource(AbstractValue.Make(command_port.get_index()))
        )
        closed = AbstractValue.Make(InputPortIndex(start_port.get_index()))
        gate = builder.AddNamedSystem("gate", ZeroOrderHold(_ONCE, closed, self.time_step))
        builder.Connect(opened.get_output_port(), gate.get_input_port())
        builder.Connect(gate.get_output_port(), switch.get_port_selector_input_port())
        builder.Connect(self._start.get_output_port(), start_port)
        builder.ExportInput(command_port, "u")
        self._lag = builder.AddNamedSystem(
            "lag", LinearSystem(*LagMatrices(self.time_constant, self.time_step, m), self.time_step)
        )
        builder.Connect(switch.get_output_port(), self._lag.get_input_port())
        builder.ExportOutput(self._lag.get_output_port(), "y")
        builder.BuildInto(self)
        self.set_name("sampled_first_order_lag")

    def SetOutput(self, context: Context, torque: np.ndarray) -> None:
        """Start from ``torque`` (size m) in this block's ``context``: tau at the first step,
        and the output over it."""
        torque = np.asarray(torque, float)
        self.GetMutableSubsystemContext(self._lag, context).SetDiscreteState(
            np.concatenate([torque, torque])
        )
        start = self.GetMutableSubsystemContext(self._start, context)
        self._start.get_mutable_source_value(start).SetFromVector(torque)
