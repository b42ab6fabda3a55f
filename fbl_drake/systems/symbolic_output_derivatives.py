"""The C++ form of xi(x) for a derived map: Drake's SymbolicVectorSystem of the derivation."""

from __future__ import annotations

from collections.abc import Sequence

from pydrake.symbolic import Expression, Variable
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import SymbolicVectorSystem


class SymbolicOutputDerivatives(Diagram):
    """xi = xi(x) evaluated by Drake's C++ ``SymbolicVectorSystem`` from the symbolic
    expressions a derivation produced (``DerivedLinearization.bound_xi``: the true
    plant's parameter values substituted), without a Python call when it is evaluated.
    The same xi as :class:`~fbl_drake.systems.output_derivatives.OutputDerivatives` on
    that map to round-off (the derivation's compiled functions evaluate the same
    expressions after common-subexpression elimination; a test checks this); made by
    that block's ``MakeDrakeForm``.

    Ports:
        x (input): the plant state, size n.
        xi (output): size |gamma|.

    Args:
        state_variables: the n Variables of x the expressions are written in.
        expressions: xi's |gamma| Expressions of those Variables alone.
    """

    def __init__(self, state_variables: Sequence[Variable], expressions: Sequence[Expression]):
        super().__init__()
        builder = DiagramBuilder()
        # A SymbolicVectorSystem without state aborts when a Diagram asks for its time
        # derivatives (drake 1.51): one continuous state of zero derivative, which the
        # integrator's error control never sees (its error is exactly zero).
        still = Variable("unused")
        xi = builder.AddNamedSystem(
            "xi",
            SymbolicVectorSystem(
                state=[still],
                dynamics=[Expression(0.0)],
                input=list(state_variables),
                output=expressions,
            ),
        )
        builder.ExportInput(xi.get_input_port(), "x")
        builder.ExportOutput(xi.get_output_port(), "xi")
        builder.BuildInto(self)
