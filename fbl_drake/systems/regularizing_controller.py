"""The base of linearizing controllers that invert a decoupling matrix, floored past a
condition number: the bound, its check and the ``regularized`` port."""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import BasicVector, Context

from fbl_drake.linearization.xi_map import XiMap
from fbl_drake.systems.linearizing_controller import LinearizingController


class RegularizingController(LinearizingController):
    """A linearizing controller from a linearization's b(x) and A(x) whose inverse of A
    floors its singular values at sigma_max / ``max_condition`` where A is conditioned
    worse than ``max_condition``, and flags that step.

    Subclasses implement :meth:`IsRegularized` (beside :meth:`CalcControl` and
    :meth:`CalcDecoupling`); its value is the ``regularized`` port's.

    Ports:
        x (input), v (input), u (output): as :class:`LinearizingController`.
        regularized (output): 1.0 when A(x) was regularised, size 1.

    Args:
        linearization: the model's linearization (``num_states``, ``num_inputs``,
            ``num_outputs``).
        max_condition: the largest condition number inverted as it is (> 1).

    Raises:
        ValueError: if ``max_condition`` is not a finite number > 1.
    """

    def __init__(self, linearization: XiMap, max_condition: float):
        if not (math.isfinite(max_condition) and max_condition > 1):
            raise ValueError(f"max_condition must be a finite number > 1, got {max_condition!r}")
        super().__init__(
            linearization.num_states,
            linearization.num_inputs,
            num_outputs=linearization.num_outputs,
        )
        self._linearization = linearization
        self._max_condition = float(max_condition)
        self.DeclareVectorOutputPort("regularized", 1, self._calc_regularized)

    @property
    def linearization(self) -> XiMap:
        """The model's linearization."""
        return self._linearization

    @property
    def max_condition(self) -> float:
        return self._max_condition

    def IsRegularized(self, x: np.ndarray) -> bool:
        """True when the decoupling matrix at x is conditioned worse than
        ``max_condition`` (regularised)."""
        raise NotImplementedError

    def _calc_regularized(self, context: Context, output: BasicVector) -> None:
        output.SetAtIndex(0, float(self.IsRegularized(self._x_port.Eval(context))))
