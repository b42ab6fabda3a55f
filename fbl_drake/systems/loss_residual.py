"""The C++ form of the loss: the residual xi_{k+1} - Abar xi_k - Bbar v_k from Drake primitives."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import LinearSystem, Multiplexer

from fbl_drake.linearization.reference_chains import ReferenceModel


class LossResidual(Diagram):
    """Holds (xi_k, v_k) sampled at t_k in a discrete ``LinearSystem``; its output at
    t_{k+1} is the residual r_k = xi_{k+1} - Abar xi_k - Bbar v_k, so l_k = ||r_k||².

    Built of Drake primitives (a ``Multiplexer`` of xi and v into a ``LinearSystem`` at dt
    with s_{k+1} = (xi_k, v_k) and y = xi - [Abar Bbar] s), so it costs no Python call in a
    rollout. A ``LogVectorOutput`` sink publishing every dt records r_k at t_{k+1};
    :meth:`Losses` squares the log in numpy after the rollout. Before the first sample the
    held state is zero (the Python :class:`~fbl_drake.systems.loss_logger.LossLogger` gives
    NaN there; a rollout reads neither).

    Ports:
        xi (input): the outputs and their derivatives, size |gamma|.
        v (input): the virtual input, size q.
        residual (output): r, size |gamma|.

    Args:
        reference: the sampled reference model (gives dt, Abar, Bbar).
    """

    def __init__(self, reference: ReferenceModel):
        super().__init__()
        n, q = reference.num_xi, reference.num_inputs
        builder = DiagramBuilder()
        stack = builder.AddNamedSystem("xi_v", Multiplexer([n, q]))
        held = builder.AddNamedSystem(
            "held",
            LinearSystem(
                A=np.zeros((n + q, n + q)),
                B=np.eye(n + q),
                C=-np.hstack([reference.Abar, reference.Bbar]),
                D=np.hstack([np.eye(n), np.zeros((n, q))]),
                time_period=reference.dt,
            ),
        )
        builder.ExportInput(stack.get_input_port(0), "xi")
        builder.ExportInput(stack.get_input_port(1), "v")
        builder.Connect(stack.get_output_port(), held.get_input_port())
        builder.ExportOutput(held.get_output_port(), "residual")
        builder.BuildInto(self)

    @staticmethod
    def Losses(log: np.ndarray) -> np.ndarray:
        """l at each logged sample from a log of the residual port, (|gamma|, samples)."""
        return np.sum(log * log, axis=0)
