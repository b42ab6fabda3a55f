"""The learned correction Delta u = beta_theta(x) + alpha_theta(x) v, with theta in the Context."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from fbl_drake.bases.parameterization import Parameterization


class LearnedCorrection(LeafSystem):
    """A LeafSystem around a Parameterization; theta is numeric parameter 0 of the Context.

    Ports:
        x (input): the plant state, size n.
        v (input): the virtual input, size q.
        delta_u (output): the correction, size m (the plant's inputs; m >= q).

    Args:
        parameterization: the family beta_theta, alpha_theta.
        theta: the default parameters (default: the parameterization's initial ones).
    """

    def __init__(self, parameterization: Parameterization, theta: np.ndarray | None = None):
        super().__init__()
        self._parameterization = parameterization
        default = parameterization.initial_parameters() if theta is None else theta
        default = parameterization.check_parameters(default)
        self._theta_index = self.DeclareNumericParameter(BasicVector(default))
        self._x_port = self.DeclareVectorInputPort("x", parameterization.num_states)
        self._v_port = self.DeclareVectorInputPort("v", parameterization.num_outputs)
        self.DeclareVectorOutputPort("delta_u", parameterization.num_inputs, self._calc_delta_u)

    @property
    def parameterization(self) -> Parameterization:
        return self._parameterization

    def SetTheta(self, context: Context, theta: np.ndarray) -> None:
        """Write theta into this system's context (checked for shape and finiteness)."""
        theta = self._parameterization.check_parameters(theta)
        context.get_mutable_numeric_parameter(self._theta_index).SetFromVector(theta)

    def GetTheta(self, context: Context) -> np.ndarray:
        return context.get_numeric_parameter(self._theta_index).CopyToVector()

    def _calc_delta_u(self, context: Context, output: BasicVector) -> None:
        theta = context.get_numeric_parameter(self._theta_index).value()
        x = self._x_port.Eval(context)
        v = self._v_port.Eval(context)
        output.SetFromVector(self._parameterization.correction(theta, x, v))
