"""The linearizing law u = u_m(x, v) + Delta u_theta(x, v) as one Drake System."""

from __future__ import annotations

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Context, Diagram, DiagramBuilder
from pydrake.systems.primitives import PassThrough

from fbl_drake.bases.parameterization import Parameterization
from fbl_drake.diagrams.linearizing_law import AddLinearizingLaw, AsController, ConnectLawInputs
from fbl_drake.systems.learned_correction import LearnedCorrection
from fbl_drake.systems.linearizing_controller import LinearizingController


class LearnedLaw(Diagram):
    """u = u_m(x, v) [+ Delta u_theta(x, v)]: a nominal linearizing controller and its learned
    correction, to place in any diagram (a robot's, a user's own) or to evaluate alone.

    Ports:
        x (input): the plant's state, size n.
        v (input): the virtual input, size q (y^(gamma) = v once linearized).
        u (output): the plant's input, size m (m >= q).

    Args:
        controller: the nominal linearizing controller (a MultibodyPlant model is wrapped
            in a MultibodyLinearizingController).
        parameterization: the correction's family (None: the nominal law alone).
        theta: the correction's parameters (default: the family's initial ones).
    """

    def __init__(
        self,
        controller: LinearizingController | MultibodyPlant,
        parameterization: Parameterization | None = None,
        theta: np.ndarray | None = None,
    ):
        super().__init__()
        controller = AsController(controller)
        builder = DiagramBuilder()
        x = builder.AddNamedSystem("x", PassThrough(controller.num_states))
        v = builder.AddNamedSystem("v", PassThrough(controller.num_outputs))
        law = AddLinearizingLaw(builder, controller, parameterization, theta, name="law")
        ConnectLawInputs(builder, law, x.get_output_port(), v.get_output_port())
        builder.ExportInput(x.get_input_port(), "x")
        builder.ExportInput(v.get_input_port(), "v")
        builder.ExportOutput(law.u_hat, "u")
        builder.BuildInto(self)
        self.set_name("learned_law")
        self._correction: LearnedCorrection | None = law.correction

    @property
    def correction(self) -> LearnedCorrection | None:
        return self._correction

    def SetTheta(self, context: Context, theta: np.ndarray) -> None:
        """Write the correction's parameters into ``context`` (this diagram's)."""
        if self._correction is None:
            raise ValueError("this law has no learned correction: it takes no theta")
        self._correction.SetTheta(self.GetMutableSubsystemContext(self._correction, context), theta)

    def CalcCorrection(self, context: Context) -> np.ndarray:
        """Delta u_theta at the inputs fixed in ``context`` (by :meth:`CalcInput`: cached,
        not computed again); zeros for a law without a correction."""
        if self._correction is None:
            return np.zeros(self.get_output_port(0).size())
        sub = self.GetSubsystemContext(self._correction, context)
        return self._correction.get_output_port().Eval(sub).copy()

    def CalcInput(self, context: Context, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """u(x, v) with the parameters held in ``context`` (its input ports are fixed)."""
        self.get_input_port(0).FixValue(context, np.asarray(x, float))
        self.get_input_port(1).FixValue(context, np.asarray(v, float))
        return self.get_output_port(0).Eval(context).copy()
