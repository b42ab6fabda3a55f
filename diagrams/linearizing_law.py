"""The linearizing law u_hat = u_m(x, v) + Delta u_theta(x, v), added to a builder."""

from dataclasses import dataclass

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Adder

from fbl_drake.bases.parameterization import Parameterization
from fbl_drake.linearization.reference_chains import ReferenceModel
from fbl_drake.systems.learned_correction import LearnedCorrection
from fbl_drake.systems.multibody_linearizing_controller import MultibodyLinearizingController


@dataclass
class LinearizingLaw:
    """Handles of u_hat = u_m(x, v) + Delta u_theta(x, v) inside a builder."""

    controller: MultibodyLinearizingController
    correction: LearnedCorrection | None
    u_hat: object  # the system whose output port 0 is u_hat


def AddLinearizingLaw(
    builder: DiagramBuilder,
    model: MultibodyPlant,
    parameterization: Parameterization | None = None,
    theta: np.ndarray | None = None,
    name: str = "linearizing_law",
) -> LinearizingLaw:
    """Add u_hat(x, v) = u_m(x, v) [+ Delta u_theta(x, v)] to ``builder``; inputs unconnected.

    Args:
        builder: the builder to add to.
        model: the MultibodyPlant the linearizing controller is built from (nominal model,
            or the true plant for the ideal controller).
        parameterization: the learned correction's family; ``None`` adds no correction.
        theta: default parameters of the correction.
        name: prefix of the added systems' names.
    """
    controller = builder.AddNamedSystem(f"{name}/nominal", MultibodyLinearizingController(model))
    if parameterization is None:
        return LinearizingLaw(controller, None, controller)
    correction = builder.AddNamedSystem(
        f"{name}/correction", LearnedCorrection(parameterization, theta)
    )
    q = parameterization.num_inputs
    adder = builder.AddNamedSystem(f"{name}/u_hat", Adder(2, q))
    builder.Connect(controller.get_output_port(), adder.get_input_port(0))
    builder.Connect(correction.get_output_port(), adder.get_input_port(1))
    return LinearizingLaw(controller, correction, adder)


def ConnectLawInputs(builder: DiagramBuilder, law: LinearizingLaw, x_port, v_port) -> None:
    """Wire the state and virtual input into every block of the law."""
    for system in (law.controller, law.correction):
        if system is not None:
            builder.Connect(x_port, system.GetInputPort("x"))
            builder.Connect(v_port, system.GetInputPort("v"))


def CheckLoopSizes(
    plant: MultibodyPlant,
    model: MultibodyPlant,
    xi_selector: np.ndarray,
    reference: ReferenceModel,
    parameterization: Parameterization | None,
) -> tuple[int, int, np.ndarray]:
    """Check that plant, model, xi selector, reference model and correction agree.

    Returns:
        (n, q, xi_selector as a float array).

    Raises:
        ValueError: naming the first mismatch.
    """
    n, q = plant.num_multibody_states(), plant.num_actuators()
    xi_selector = np.array(xi_selector, float)
    if xi_selector.shape != (reference.num_xi, n):
        raise ValueError(
            f"xi_selector must have shape ({reference.num_xi}, {n}), got {xi_selector.shape}"
        )
    if reference.num_inputs != q:
        raise ValueError(
            f"reference model has {reference.num_inputs} inputs, plant has {q} actuators"
        )
    if model.num_multibody_states() != n:
        raise ValueError(f"model has {model.num_multibody_states()} states, plant has {n}")
    if parameterization is not None and (
        (parameterization.num_states, parameterization.num_inputs) != (n, q)
    ):
        raise ValueError(
            f"parameterization is for (n, q) = ({parameterization.num_states}, "
            f"{parameterization.num_inputs}), plant has ({n}, {q})"
        )
    return n, q, xi_selector
