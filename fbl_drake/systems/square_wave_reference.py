"""A square-wave reference: set points alternating between a high and a low level."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from fbl_drake import checks
from fbl_drake.linearization.reference_chains import check_relative_degree
from fbl_drake.systems.per_output_values import PerOutputValues


class SquareWaveReference(LeafSystem):
    """Set points y_d,j(t) = high_j for t in [k T, (k + 1/2) T), low_j for the second half.

    Every derivative of a set point is taken as zero, so xi_d holds the level in each y slot
    and zeros elsewhere, and the feedforward is zero. ``low``, ``high`` (each of size q) and
    ``period`` (size 1) are numeric parameters 0-2 of the Context.

    Ports:
        xi_d (output): the levels in the y_j slots, zeros in the derivative slots, size |gamma|.
        feedforward (output): zeros, size q.

    Args:
        relative_degree: (gamma_1, ..., gamma_q), each >= 1.
        low: per-output level of the second half-period (scalar or length q).
        high: per-output level of the first half-period (scalar or length q).
        period: the full period T in s (finite, > 0).

    Raises:
        ValueError: if the relative degree is not positive integers, a level is not finite
            or has the wrong length, or the period is not finite and > 0.
    """

    def __init__(
        self,
        relative_degree: Sequence[int],
        low: float | Sequence[float],
        high: float | Sequence[float],
        period: float,
    ):
        super().__init__()
        self._gamma = check_relative_degree(relative_degree)
        q, n = len(self._gamma), sum(self._gamma)
        self._q = q
        # Index of y_j within xi: the first slot of output j's chain.
        self._y_slots = np.cumsum((0,) + self._gamma[:-1])
        self._low_index = self.DeclareNumericParameter(BasicVector(PerOutputValues("low", low, q)))
        self._high_index = self.DeclareNumericParameter(
            BasicVector(PerOutputValues("high", high, q))
        )
        self._period_index = self.DeclareNumericParameter(
            BasicVector([checks.positive("period", period)])
        )
        depends = {self.time_ticket(), self.all_parameters_ticket()}
        self.DeclareVectorOutputPort("xi_d", n, self._calc_xi_d, prerequisites_of_calc=depends)
        self.DeclareVectorOutputPort(
            "feedforward", q, self._calc_feedforward, prerequisites_of_calc={self.nothing_ticket()}
        )

    @property
    def relative_degree(self) -> tuple[int, ...]:
        return self._gamma

    def SetSquareWave(
        self,
        context: Context,
        low: float | Sequence[float] | None = None,
        high: float | Sequence[float] | None = None,
        period: float | None = None,
    ) -> None:
        """Write the given fields (the others are kept) into this system's context."""
        if low is not None:
            low = PerOutputValues("low", low, self._q)
            context.get_mutable_numeric_parameter(self._low_index).SetFromVector(low)
        if high is not None:
            high = PerOutputValues("high", high, self._q)
            context.get_mutable_numeric_parameter(self._high_index).SetFromVector(high)
        if period is not None:
            period = checks.positive("period", period)
            context.get_mutable_numeric_parameter(self._period_index).SetAtIndex(0, period)

    def GetSquareWave(self, context: Context) -> dict[str, np.ndarray | float]:
        """The levels (each of size q) and the period held in this system's context."""
        return {
            "low": context.get_numeric_parameter(self._low_index).CopyToVector(),
            "high": context.get_numeric_parameter(self._high_index).CopyToVector(),
            "period": context.get_numeric_parameter(self._period_index).GetAtIndex(0),
        }

    def _calc_xi_d(self, context: Context, output: BasicVector) -> None:
        period = context.get_numeric_parameter(self._period_index).GetAtIndex(0)
        # The tolerance puts a switching instant that is a multiple of dt (up to rounding)
        # in the half-period it starts, the same convention as the sampled sources.
        half = math.floor(2.0 * context.get_time() / period + 1e-9)
        level_index = self._high_index if half % 2 == 0 else self._low_index
        xi_d = np.zeros(output.size())
        xi_d[self._y_slots] = context.get_numeric_parameter(level_index).value()
        output.SetFromVector(xi_d)

    def _calc_feedforward(self, context: Context, output: BasicVector) -> None:
        output.SetZero()
