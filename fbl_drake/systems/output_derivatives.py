"""The block xi(x): the outputs and their derivatives, computed from the plant state."""

from __future__ import annotations

from pydrake.systems.framework import BasicVector, Context, LeafSystem

from fbl_drake.linearization.xi_map import XiMap


class OutputDerivatives(LeafSystem):
    """xi = xi(x) for an XiMap that is nonlinear in x (a ``MatrixGain`` does the linear case).

    In simulation xi is computed from the true plant's state with the true parameters:
    it is what the plant's sensors measure (a finite-difference estimator of sampled
    outputs would take its place on a real plant).

    Ports:
        x (input): the plant state, size n.
        xi (output): size |gamma|.

    Args:
        xi_map: the map, usually the true plant's derived linearization.
    """

    def __init__(self, xi_map: XiMap):
        super().__init__()
        self._xi_map = xi_map
        self._x_port = self.DeclareVectorInputPort("x", xi_map.num_states)
        self.DeclareVectorOutputPort("xi", xi_map.num_xi, self._calc_xi)

    @property
    def xi_map(self) -> XiMap:
        return self._xi_map

    def _calc_xi(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._xi_map.xi(self._x_port.Eval(context)))
