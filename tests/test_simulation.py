"""What counts as a diverged simulation (``AdvanceDiverges``): Drake's own error of a
diverging integration, and nothing else; an error of a system's code propagates."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LogVectorOutput

from fbl_drake.diagrams.simulation import AdvanceDiverges, ConfigureSimulator


class Blowup(LeafSystem):
    """x' = x², which reaches infinity at t = 1 / x(0); its output fails with ``error``
    (when given) once x exceeds 2."""

    def __init__(self, error: type[Exception] | None = None):
        super().__init__()
        self._error = error
        self.DeclareContinuousState(1)
        self.DeclareVectorOutputPort("x", 1, self._output)

    def DoCalcTimeDerivatives(self, context, derivatives):
        x = context.get_continuous_state_vector().GetAtIndex(0)
        derivatives.get_mutable_vector().SetAtIndex(0, x * x)

    def _output(self, context, output: BasicVector) -> None:
        x = context.get_continuous_state_vector().GetAtIndex(0)
        if self._error is not None and x > 2:
            raise self._error(f"a bug of this system at x = {x}")
        output.SetAtIndex(0, x)


def simulator_of(system: LeafSystem, x0: float) -> Simulator:
    builder = DiagramBuilder()
    builder.AddSystem(system)
    LogVectorOutput(system.get_output_port(), builder, 0.01)  # evaluates the output
    simulator = Simulator(builder.Build())
    ConfigureSimulator(simulator)
    simulator.get_mutable_context().SetContinuousState([x0])
    return simulator


def test_a_diverging_integration_counts_as_diverged():
    # From x(0) = 1 the solution leaves for infinity at t = 1: the step floor is reached.
    assert AdvanceDiverges(simulator_of(Blowup(), 1.0), 2.0, initialize=True)
    simulator = simulator_of(Blowup(), 0.1)  # reaches 0.1 / (1 - 0.1 t): 0.2 at t = 5
    assert not AdvanceDiverges(simulator, 5.0, initialize=True)
    np.testing.assert_allclose(
        simulator.get_context().get_continuous_state_vector()[0], 0.2, rtol=1e-3
    )


@pytest.mark.parametrize("error", [ValueError, NotImplementedError, ZeroDivisionError])
def test_an_error_of_a_system_s_code_is_not_a_divergence(error):
    with pytest.raises(error, match="a bug of this system"):
        AdvanceDiverges(simulator_of(Blowup(error), 1.0), 2.0, initialize=True)
