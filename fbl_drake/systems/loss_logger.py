"""The loss system: emits the sampled loss l_k = ||Bbar v_k - (xi_{k+1} - Abar xi_k)||²."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from fbl_drake.linearization.reference_chains import ReferenceModel


class LossLogger(LeafSystem):
    """Keeps (xi_k, v_k) sampled at t_k in discrete state; its output at t_{k+1} is l_k.

    The output is computed from the held (xi_k, v_k) and the current xi input, so a
    ``LogVectorOutput`` sink publishing every dt records l_k at t_{k+1}; before the first
    sample the output is NaN.

    Ports:
        xi (input): the outputs and their derivatives, size |gamma|.
        v (input): the virtual input, size q.
        loss (output): size 1.

    Args:
        reference: the sampled reference model (gives dt, Abar, Bbar).
    """

    def __init__(self, reference: ReferenceModel):
        super().__init__()
        self._reference = reference
        n, q = reference.num_xi, reference.num_inputs
        self._n, self._q = n, q
        initial = np.concatenate([np.zeros(n + q), [0.0]])  # xi_k, v_k, valid flag
        self._state_index = self.DeclareDiscreteState(initial)
        self._xi_port = self.DeclareVectorInputPort("xi", n)
        self._v_port = self.DeclareVectorInputPort("v", q)
        self.DeclarePeriodicDiscreteUpdateEvent(reference.dt, 0.0, self._sample)
        self.DeclareVectorOutputPort(
            "loss", 1, self._calc_loss, prerequisites_of_calc={self.all_sources_ticket()}
        )

    @staticmethod
    def Losses(log: np.ndarray) -> np.ndarray:
        """l at each logged sample from a log of the loss port, (1, samples)."""
        return log[0]

    def _sample(self, context: Context, discrete_state) -> None:
        xi = self._xi_port.Eval(context)
        v = self._v_port.Eval(context)
        discrete_state.get_mutable_vector(self._state_index).SetFromVector(
            np.concatenate([xi, v, [1.0]])
        )

    def _calc_loss(self, context: Context, output: BasicVector) -> None:
        held = context.get_discrete_state(self._state_index).value()
        if held[-1] < 0.5:
            output.SetAtIndex(0, np.nan)
            return
        n = self._n
        xi_k, v_k = held[:n], held[n : n + self._q]
        xi_next = self._xi_port.Eval(context)
        output.SetAtIndex(0, float(self._reference.loss(xi_k, xi_next, v_k)))
