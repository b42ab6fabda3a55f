"""A sinusoidal reference: y_d,j(t) = offset_j + amplitude_j sin(omega_j t + phase_j)."""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence

import numpy as np
from pydrake.systems.framework import Context

from fbl_drake.linearization.reference_chains import check_relative_degree
from fbl_drake.systems.closed_form_reference import (
    ClosedFormReference,
    ReferenceParameters,
    sinusoid_chain,
)
from fbl_drake.systems.per_output_values import PerOutputValues


def _output_chain(j: int, t: float, order: int, parameters: ReferenceParameters) -> np.ndarray:
    chain = sinusoid_chain(
        t, order, parameters["amplitude"][j], parameters["frequency"][j], parameters["phase"][j]
    )
    chain[0] += parameters["offset"][j]
    return chain


class SinusoidReference(ClosedFormReference):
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
        q = len(check_relative_degree(relative_degree))
        super().__init__(
            relative_degree,
            chains=[functools.partial(_output_chain, j) for j in range(q)],
            parameters=dict(amplitude=amplitude, frequency=frequency, phase=phase, offset=offset),
        )

    def _check(self, values: Mapping[str, object]) -> dict[str, np.ndarray]:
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
        self.SetReference(context, **{k: v for k, v in given.items() if v is not None})

    def GetSinusoid(self, context: Context) -> dict[str, np.ndarray]:
        """The fields held in this system's context, each of size q."""
        return self.GetReference(context)
