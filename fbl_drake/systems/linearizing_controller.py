"""The one interface of linearizing controllers: ports x, v -> u, and the same maps in numpy."""

from __future__ import annotations

import sys

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.common.cpp_template import TemplateClass
from pydrake.systems.framework import (
    BasicVector_,
    Context,
    LeafSystem_,
    System_,
    SystemScalarConverter,
)

from fbl_drake.drake_templates import InstantiateTemplate

#: The scalar types a linearizing controller may be instantiated for.
SCALARS = (float, AutoDiffXd)


@TemplateClass.define(
    "LinearizingController_", param_list=[(T,) for T in SCALARS], scope=sys.modules[__name__]
)
def LinearizingController_(param):
    (T,) = param

    class LinearizingControllerImpl(LeafSystem_[T]):
        """u = beta(x) + alpha(x) v, chosen so that the model's outputs obey y^(gamma) = v.

        Every linearizing controller of the library (from a MultibodyPlant's inverse
        dynamics, or derived from any control-affine model's Lie derivatives) offers this
        interface, so the training and tracking diagrams, evaluation and the least-squares
        relabelling take either. ``LinearizingController_[T]`` is its instantiation for the
        scalar type T (float, AutoDiffXd) of a scalar-convertible controller;
        ``LinearizingController`` is the float one.

        Ports:
            x (input): the plant state, size n.
            v (input): the virtual input, size q.
            u (output): the plant input, size m (m >= q; m = q for a square plant).

        Subclasses implement :meth:`CalcControl` and :meth:`CalcDecoupling`.

        Args:
            num_states: n.
            num_inputs: m, the size of u.
            converter: the scalar converter of a scalar-convertible subclass (None: none).
            num_outputs: q, the size of v (default: m).

        Raises:
            ValueError: unless 1 <= q <= m.
        """

        def __init__(
            self,
            num_states: int,
            num_inputs: int,
            converter: SystemScalarConverter | None = None,
            num_outputs: int | None = None,
        ):
            if converter is None:
                LeafSystem_[T].__init__(self)
            else:
                LeafSystem_[T].__init__(self, converter)
            self._num_states, self._num_inputs = int(num_states), int(num_inputs)
            self._num_outputs = self._num_inputs if num_outputs is None else int(num_outputs)
            if not 1 <= self._num_outputs <= self._num_inputs:
                raise ValueError(
                    f"a linearizing controller needs 1 <= q <= m: q = {self._num_outputs} "
                    f"virtual inputs (outputs), m = {self._num_inputs} plant inputs"
                )
            self._x_port = self.DeclareVectorInputPort("x", self._num_states)
            self._v_port = self.DeclareVectorInputPort("v", self._num_outputs)
            self._u_port = self.DeclareVectorOutputPort("u", self._num_inputs, self._calc_u)

        @property
        def num_states(self) -> int:
            return self._num_states

        @property
        def num_inputs(self) -> int:
            """m, the size of the plant input u."""
            return self._num_inputs

        @property
        def num_outputs(self) -> int:
            """q, the size of the virtual input v (the number of outputs)."""
            return self._num_outputs

        def CalcControl(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
            """u(x, v) for one state and virtual input (numpy, outside any diagram)."""
            raise NotImplementedError

        def CalcDecoupling(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            """(beta(x), alpha(x)) with u = beta + alpha v: beta (m,), alpha (m, q)."""
            raise NotImplementedError

        def CalcDecouplings(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            """:meth:`CalcDecoupling` for states (N, n): beta (N, m) and alpha (N, m, q).

            This one calls :meth:`CalcDecoupling` state by state; a subclass may vectorise
            it.
            """
            pairs = [self.CalcDecoupling(state) for state in np.atleast_2d(np.asarray(x, float))]
            beta = np.array([np.asarray(b, float) for b, _ in pairs])
            alpha = np.array([np.asarray(a, float) for _, a in pairs])
            return beta, alpha

        def RegularizedStates(self, x: np.ndarray) -> np.ndarray:
            """For states (N, n): True where the controller regularised its decoupling
            matrix rather than inverting it exactly (never, for controllers that do not)."""
            return np.zeros(len(np.atleast_2d(x)), bool)

        def MakeDrakeForm(self) -> System_[T] | None:
            """A new System of Drake's C++ parts with this block's ports (x, v -> u) and
            its outputs to round-off, for a diagram that wants no Python call in its
            loop; None where the controller has no such form (this one: none)."""
            return None

        def _calc_u(self, context: Context, output: BasicVector_[T]) -> None:
            output.SetFromVector(
                self.CalcControl(self._x_port.Eval(context), self._v_port.Eval(context))
            )

    return LinearizingControllerImpl


#: The float instantiation, the base of every controller in a training or tracking diagram.
LinearizingController, _ = InstantiateTemplate(LinearizingController_, [(T,) for T in SCALARS])
