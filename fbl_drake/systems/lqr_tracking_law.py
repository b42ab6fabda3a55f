"""The tracking law of the linearized plant: v = feedforward - K (xi - xi_d), K from LQR."""

from __future__ import annotations

import numpy as np
from pydrake.systems.controllers import DiscreteTimeLinearQuadraticRegulator
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from fbl_drake import checks
from fbl_drake.linearization.reference_chains import ReferenceModel


class LqrTrackingLaw(LeafSystem):
    """v = feedforward - K (xi - xi_d), with K the discrete-time LQR gain of (Abar, Bbar).

    The gain minimises sum_k e_k' Q e_k + v_k' R v_k for the sampled reference model
    e_{k+1} = Abar e_k + Bbar v_k, with Q = state_cost I and R = input_cost I. The law is
    memoryless (direct feedthrough from every input); in a diagram its output is sampled by
    the controller's ZeroOrderHold. K is numeric parameter 0 of the Context, stored row-major.

    Ports:
        xi (input): the outputs and their derivatives, stacked per output, size |gamma|.
        xi_d (input): the desired xi, same layout, size |gamma|.
        feedforward (input): the desired y_j^(gamma_j), size q.
        v (output): the virtual input, size q.

    Args:
        reference: the sampled reference model (gives Abar, Bbar).
        state_cost: weight of the tracking error, Q = state_cost I (finite, > 0).
        input_cost: weight of the virtual input, R = input_cost I (finite, > 0).

    Raises:
        ValueError: if a cost is not a finite number > 0.
    """

    def __init__(
        self, reference: ReferenceModel, state_cost: float = 10.0, input_cost: float = 1.0
    ):
        super().__init__()
        self._state_cost = checks.positive("state_cost", state_cost)
        self._input_cost = checks.positive("input_cost", input_cost)
        self._reference = reference
        n, q = reference.num_xi, reference.num_inputs
        self._n, self._q = n, q
        K, _ = DiscreteTimeLinearQuadraticRegulator(
            np.asarray(reference.Abar),
            np.asarray(reference.Bbar),
            self._state_cost * np.eye(n),
            self._input_cost * np.eye(q),
        )
        self._default_K = np.array(K, float).reshape(q, n)
        self._default_K.setflags(write=False)
        self._K_index = self.DeclareNumericParameter(BasicVector(self._default_K.ravel()))
        self._xi_port = self.DeclareVectorInputPort("xi", n)
        self._xi_d_port = self.DeclareVectorInputPort("xi_d", n)
        self._feedforward_port = self.DeclareVectorInputPort("feedforward", q)
        self.DeclareVectorOutputPort("v", q, self._calc_v)

    @property
    def reference(self) -> ReferenceModel:
        return self._reference

    @property
    def state_cost(self) -> float:
        return self._state_cost

    @property
    def input_cost(self) -> float:
        return self._input_cost

    @property
    def K(self) -> np.ndarray:
        """The default LQR gain, shape (q, |gamma|), read-only."""
        return self._default_K

    def GetK(self, context: Context) -> np.ndarray:
        """The gain held in this system's context, shape (q, |gamma|)."""
        return context.get_numeric_parameter(self._K_index).CopyToVector().reshape(self._q, self._n)

    def SetK(self, context: Context, K: np.ndarray) -> None:
        """Write a gain of shape (q, |gamma|) into this system's context."""
        K = np.asarray(K, float)
        if K.shape != (self._q, self._n):
            raise ValueError(f"K must have shape ({self._q}, {self._n}), got {K.shape}")
        if not np.all(np.isfinite(K)):
            raise ValueError("K holds non-finite values")
        context.get_mutable_numeric_parameter(self._K_index).SetFromVector(K.ravel())

    def _calc_v(self, context: Context, output: BasicVector) -> None:
        K = context.get_numeric_parameter(self._K_index).value().reshape(self._q, self._n)
        xi = self._xi_port.Eval(context)
        xi_d = self._xi_d_port.Eval(context)
        feedforward = self._feedforward_port.Eval(context)
        output.SetFromVector(feedforward - K @ (xi - xi_d))
