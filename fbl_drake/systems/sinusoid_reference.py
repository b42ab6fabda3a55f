"""A sinusoidal reference: y_d,j(t) = offset_j + amplitude_j sin(omega_j t + phase_j)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from fbl_drake.linearization.reference_chains import check_relative_degree
from fbl_drake.systems.per_output_values import PerOutputValues

_FIELDS = ("amplitude", "frequency", "phase", "offset")


class SinusoidReference(LeafSystem):
    """Desired outputs y_d,j(t) = offset_j + amplitude_j sin(omega_j t + phase_j).

    The derivatives are analytic: y_d,j^(k) = amplitude_j omega_j^k sin(omega_j t + phase_j
    + k pi / 2) for k >= 1. Amplitude, frequency, phase and offset are numeric parameters
    0-3 of the Context (each of size q), so one diagram follows any sinusoid.

    Ports:
        xi_d (output): (y_d,1, ..., y_d,1^(gamma_1 - 1), ..., y_d,q^(gamma_q - 1)), size |gamma|.
        feedforward (output): (y_d,1^(gamma_1), ..., y_d,q^(gamma_q)), size q.

    Args:
        relative_degree: (gamma_1, ..., gamma_q), each >= 1.
        amplitude: per-output amplitude (scalar or length q).
        frequency: per-output angular frequency omega_j in rad/s (scalar or length q, >= 0).
        phase: per-output phase in rad (scalar or length q).
        offset: per-output offset (scalar or length q).

    Raises:
        ValueError: if the relative degree is not positive integers, a value is not finite,
            has the wrong length, or a frequency is negative.
    """

    def __init__(
        self,
        relative_degree: Sequence[int],
        amplitude: float | Sequence[float],
        frequency: float | Sequence[float],
        phase: float | Sequence[float] = 0.0,
        offset: float | Sequence[float] = 0.0,
    ):
        super().__init__()
        self._gamma = check_relative_degree(relative_degree)
        q, n = len(self._gamma), sum(self._gamma)
        self._q = q
        defaults = self._check(amplitude=amplitude, frequency=frequency, phase=phase, offset=offset)
        self._indices = {
            name: self.DeclareNumericParameter(BasicVector(defaults[name])) for name in _FIELDS
        }
        depends = {self.time_ticket(), self.all_parameters_ticket()}
        self.DeclareVectorOutputPort("xi_d", n, self._calc_xi_d, prerequisites_of_calc=depends)
        self.DeclareVectorOutputPort(
            "feedforward", q, self._calc_feedforward, prerequisites_of_calc=depends
        )

    @property
    def relative_degree(self) -> tuple[int, ...]:
        return self._gamma

    def _check(self, **values) -> dict[str, np.ndarray]:
        checked = {name: PerOutputValues(name, value, self._q) for name, value in values.items()}
        frequency = checked.get("frequency")
        if frequency is not None and np.any(frequency < 0):
            raise ValueError(f"frequency must be >= 0 rad/s, got {values['frequency']!r}")
        return checked

    def SetSinusoid(
        self,
        context: Context,
        amplitude: float | Sequence[float] | None = None,
        frequency: float | Sequence[float] | None = None,
        phase: float | Sequence[float] | None = None,
        offset: float | Sequence[float] | None = None,
    ) -> None:
        """Write the given fields (the others are kept) into this system's context."""
        given = dict(amplitude=amplitude, frequency=frequency, phase=phase, offset=offset)
        checked = self._check(**{k: v for k, v in given.items() if v is not None})
        for name, value in checked.items():
            context.get_mutable_numeric_parameter(self._indices[name]).SetFromVector(value)

    def GetSinusoid(self, context: Context) -> dict[str, np.ndarray]:
        """The fields held in this system's context, each of size q."""
        return {
            name: context.get_numeric_parameter(index).CopyToVector()
            for name, index in self._indices.items()
        }

    def _derivative(self, context: Context, j: int, k: int) -> float:
        """y_d,j^(k) at the context's time."""
        amplitude, frequency, phase, offset = (
            context.get_numeric_parameter(self._indices[name]).GetAtIndex(j) for name in _FIELDS
        )
        angle = frequency * context.get_time() + phase + 0.5 * k * math.pi
        value = amplitude * frequency**k * math.sin(angle)
        return value + offset if k == 0 else value

    def _calc_xi_d(self, context: Context, output: BasicVector) -> None:
        values = [
            self._derivative(context, j, k) for j, g in enumerate(self._gamma) for k in range(g)
        ]
        output.SetFromVector(values)

    def _calc_feedforward(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector([self._derivative(context, j, g) for j, g in enumerate(self._gamma)])
