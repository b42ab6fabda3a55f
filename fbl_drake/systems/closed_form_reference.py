"""References given in closed form: per output, y_d,j(t) and its derivatives up to gamma_j."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

import numpy as np
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from fbl_drake import checks
from fbl_drake.linearization.reference_chains import check_relative_degree

#: The parameters a chain function reads: name -> float (scalar parameters) or array.
ReferenceParameters = Mapping[str, float | np.ndarray]
#: ``chain(t, order, parameters)`` -> (y_d,j(t), y_d,j'(t), ..., y_d,j^(order)(t)).
OutputChain = Callable[[float, int, ReferenceParameters], Sequence[float] | np.ndarray]


def sinusoid_chain(
    t: float, order: int, amplitude: float, frequency: float, phase: float = 0.0
) -> np.ndarray:
    """(s, s', ..., s^(order)) of s(t) = amplitude sin(frequency t + phase), exactly.

    s^(k)(t) = amplitude frequency^k sin(frequency t + phase + k pi / 2).
    """
    k = np.arange(order + 1)
    return amplitude * float(frequency) ** k * np.sin(frequency * t + phase + 0.5 * math.pi * k)


def polynomial_chain(t: float, order: int, coefficients: Sequence[float]) -> np.ndarray:
    """(p, p', ..., p^(order)) of p(t) = c_0 + c_1 t + c_2 t² + ..., exactly."""
    polynomial = np.polynomial.Polynomial(coefficients)
    return np.array([polynomial.deriv(k)(t) for k in range(order + 1)])


def check_finite_number(name: str, value: object, minimum: float | None = None) -> float:
    """``value`` as a float if it is a finite real number (and >= ``minimum`` if given).

    Raises:
        ValueError: naming ``name`` otherwise.
    """
    number = checks.finite_number(name, value)
    return number if minimum is None else float(checks.at_least(name, number, minimum))


def check_num_outputs(relative_degree: Sequence[int], outputs: Sequence[str]) -> tuple[int, ...]:
    """``relative_degree`` as a tuple, if it has one entry per name in ``outputs``.

    Raises:
        ValueError: naming the outputs otherwise.
    """
    try:
        values = tuple(relative_degree)
    except TypeError:
        values = None
    if values is None or len(values) != len(outputs):
        raise ValueError(
            f"relative degree must have {len(outputs)} entries, one per output "
            f"({', '.join(outputs)}), got {relative_degree!r}"
        )
    return values


class ClosedFormReference(LeafSystem):
    """Desired outputs whose derivatives are known in closed form (no numerical differencing).

    Output j is described by a chain function ``chains[j](t, order, parameters)`` that returns
    (y_d,j, y_d,j', ..., y_d,j^(order)) at time t. The reference's parameters are numeric
    parameters of the Context, one group per name in the order given, and every chain
    function reads them by name, so one diagram follows any member of the family by editing
    a context. Subclasses are thin constructors: they name the parameters, validate them
    (``_check``) and give the chain functions.

    Ports:
        xi_d (output): (y_d,1, ..., y_d,1^(gamma_1 - 1), ..., y_d,q^(gamma_q - 1)), size |gamma|.
        feedforward (output): (y_d,1^(gamma_1), ..., y_d,q^(gamma_q)), size q.

    Args:
        relative_degree: (gamma_1, ..., gamma_q), each >= 1.
        chains: one chain function per output.
        parameters: name -> default value (a number, or a 1-D array), validated by
            ``_check``. A number is handed to the chains as a float, an array as an array.

    Raises:
        ValueError: if the relative degree is not positive integers, the number of chains is
            not q, a parameter is invalid, or a chain does not return gamma_j + 1 finite
            values at t = 0.
    """

    def __init__(
        self,
        relative_degree: Sequence[int],
        chains: Sequence[OutputChain],
        parameters: Mapping[str, object],
    ):
        super().__init__()
        self._gamma = check_relative_degree(relative_degree)
        self._q = q = len(self._gamma)
        self._chains = tuple(chains)
        if len(self._chains) != q:
            raise ValueError(
                f"{type(self).__name__} has {len(self._chains)} outputs, but the relative "
                f"degree {self._gamma} has {q} entries"
            )
        defaults = self._check(dict(parameters))
        self._scalars = {name for name, value in defaults.items() if np.ndim(value) == 0}
        self._indices = {
            name: self.DeclareNumericParameter(BasicVector(np.atleast_1d(value)))
            for name, value in defaults.items()
        }
        # Evaluate once, so that a chain of the wrong length fails here and not in a Calc.
        self._evaluate(0.0, defaults)
        depends = {self.time_ticket(), self.all_parameters_ticket()}
        self.DeclareVectorOutputPort(
            "xi_d", sum(self._gamma), self._calc_xi_d, prerequisites_of_calc=depends
        )
        self.DeclareVectorOutputPort(
            "feedforward", q, self._calc_feedforward, prerequisites_of_calc=depends
        )

    @property
    def relative_degree(self) -> tuple[int, ...]:
        return self._gamma

    #: Parameters that must also be >= 0 (a radius, a frequency).
    NON_NEGATIVE: tuple[str, ...] = ()

    def _check(self, values: Mapping[str, object]) -> dict[str, float | np.ndarray]:
        """Validate parameter values; by default each must be a finite number, and those
        named in :attr:`NON_NEGATIVE` >= 0.

        Subclasses override this for arrays. It sees the constructor's full set of
        defaults and, from ``SetReference``, only the fields being set.
        """
        return {
            name: check_finite_number(name, value, 0.0 if name in self.NON_NEGATIVE else None)
            for name, value in values.items()
        }

    def SetReference(self, context: Context, **values: object) -> None:
        """Write the given parameters (the others are kept) into this system's context.

        Raises:
            ValueError: for an unknown name or an invalid value.
        """
        unknown = sorted(set(values) - set(self._indices))
        if unknown:
            raise ValueError(
                f"{type(self).__name__} has no parameter {', '.join(unknown)}; "
                f"its parameters are {', '.join(self._indices)}"
            )
        for name, value in self._check(values).items():
            context.get_mutable_numeric_parameter(self._indices[name]).SetFromVector(
                np.atleast_1d(value)
            )

    def GetReference(self, context: Context) -> dict[str, float | np.ndarray]:
        """The parameters held in this system's context (numbers as floats)."""
        values = {}
        for name, index in self._indices.items():
            vector = context.get_numeric_parameter(index).CopyToVector()
            values[name] = float(vector[0]) if name in self._scalars else vector
        return values

    def _evaluate(self, t: float, parameters: ReferenceParameters) -> list[np.ndarray]:
        values = []
        for j, (chain, gamma) in enumerate(zip(self._chains, self._gamma, strict=True)):
            value = np.asarray(chain(t, gamma, parameters), dtype=float)
            if value.shape != (gamma + 1,) or not np.all(np.isfinite(value)):
                raise ValueError(
                    f"{type(self).__name__} output {j}: the chain must return "
                    f"{gamma + 1} finite values (y and its derivatives up to {gamma}), "
                    f"got {value!r}"
                )
            values.append(value)
        return values

    def _chains_at(self, context: Context) -> list[np.ndarray]:
        return self._evaluate(context.get_time(), self.GetReference(context))

    def _calc_xi_d(self, context: Context, output: BasicVector) -> None:
        chains = self._chains_at(context)
        output.SetFromVector(
            np.concatenate([c[:g] for c, g in zip(chains, self._gamma, strict=True)])
        )

    def _calc_feedforward(self, context: Context, output: BasicVector) -> None:
        chains = self._chains_at(context)
        output.SetFromVector([c[g] for c, g in zip(chains, self._gamma, strict=True)])
