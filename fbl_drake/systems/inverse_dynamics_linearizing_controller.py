"""The C++ form of the multibody linearizing controller: Drake's InverseDynamics and primitives."""

from __future__ import annotations

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.controllers import InverseDynamics
from pydrake.systems.framework import Context, Diagram, DiagramBuilder
from pydrake.systems.primitives import Adder, MatrixGain

from fbl_drake.systems.joint_friction import JointFriction


class InverseDynamicsLinearizingController(Diagram):
    """u = B^-1 [M(q) v + C(q, q') q' - tau_g(q) - tau_fe(q, q') - tau_e(x)] of y = q,
    built of Drake's C++ ``InverseDynamics`` (mode ``kInverseDynamics``, on the model's
    parameters) and primitives: tau_e, where the model has one, a
    :class:`~fbl_drake.systems.joint_friction.JointFriction` of the same coefficients
    through a ``MatrixGain`` of -I into an ``Adder``, then B^-1 as a ``MatrixGain`` unless
    B = I. The same u as
    :class:`~fbl_drake.systems.multibody_linearizing_controller.MultibodyLinearizingController`
    to round-off (a test checks this), without a Python call when it is evaluated; made by
    that block's ``MakeDrakeForm``, which keeps the numpy methods (``CalcControl``,
    ``CalcDecoupling``) a learner uses outside the diagram.

    Ports:
        x (input): the plant state (q, q'), size 2 nq.
        v (input): the virtual input q'', size nq.
        u (output): the actuation, size nq.

    Args:
        model: the finalized continuous MultibodyPlant the law inverts.
        actuation_inv: B^-1 of the model, (nq, nq).
        friction: tau_e(x) as a JointFriction block's coefficients, or None.
        model_context: a Context whose parameters are the model's (None: its defaults).
    """

    def __init__(
        self,
        model: MultibodyPlant,
        actuation_inv: np.ndarray,
        friction: JointFriction | None = None,
        model_context: Context | None = None,
    ):
        super().__init__()
        nv = model.num_velocities()
        builder = DiagramBuilder()
        mode = InverseDynamics.InverseDynamicsMode.kInverseDynamics
        inverse = builder.AddNamedSystem(
            "inverse_dynamics", InverseDynamics(model, mode, model_context)
        )
        x = builder.ExportInput(inverse.get_input_port_estimated_state(), "x")
        builder.ExportInput(inverse.get_input_port_desired_acceleration(), "v")
        tau = inverse.get_output_port_generalized_force()
        if friction is not None:
            tau_e = builder.AddNamedSystem(
                "tau_e",
                JointFriction(friction.viscous, friction.coulomb, friction.smoothing, nv),
            )
            negated = builder.AddNamedSystem("minus_tau_e", MatrixGain(-np.eye(nv)))
            total = builder.AddNamedSystem("tau", Adder(2, nv))
            builder.ConnectInput(x, tau_e.GetInputPort("x"))
            builder.Connect(tau_e.GetOutputPort("tau"), negated.get_input_port())
            builder.Connect(tau, total.get_input_port(0))
            builder.Connect(negated.get_output_port(), total.get_input_port(1))
            tau = total.get_output_port()
        if not np.array_equal(actuation_inv, np.eye(nv)):
            gain = builder.AddNamedSystem("actuation_inv", MatrixGain(np.asarray(actuation_inv)))
            builder.Connect(tau, gain.get_input_port())
            tau = gain.get_output_port()
        builder.ExportOutput(tau, "u")
        builder.BuildInto(self)
