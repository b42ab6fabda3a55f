"""The linearizing law u_hat = u_m(x, v) + Delta u_theta(x, v), xi(x) and the plant's state,
added to a builder: what the training and tracking diagrams share."""

from dataclasses import dataclass

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Context, DiagramBuilder, OutputPort, System
from pydrake.systems.primitives import Adder, MatrixGain

from fbl_drake.bases.parameterization import Parameterization
from fbl_drake.linearization.reference_chains import ReferenceModel
from fbl_drake.linearization.xi_map import LinearXiMap, XiMap
from fbl_drake.plant_interface import (
    CheckContextParameters,
    PlantInputPort,
    PlantStatePort,
    SetContextParameters,
)
from fbl_drake.systems.learned_correction import LearnedCorrection
from fbl_drake.systems.linearizing_controller import LinearizingController
from fbl_drake.systems.multibody_linearizing_controller import MultibodyLinearizingController
from fbl_drake.systems.output_derivatives import OutputDerivatives


@dataclass
class LinearizingLaw:
    """Handles of u_hat = u_m(x, v) + Delta u_theta(x, v) inside a builder: ``nominal`` is
    the block of u_m in the diagram (``controller`` itself, or its C++ form), ``controller``
    the linearizing controller whose numpy methods a learner calls."""

    controller: LinearizingController
    correction: LearnedCorrection | None
    u_hat: OutputPort
    nominal: System | None = None

    def __post_init__(self) -> None:
        if self.nominal is None:
            self.nominal = self.controller


def AsController(model: LinearizingController | MultibodyPlant) -> LinearizingController:
    """``model`` itself if it is a linearizing controller; a MultibodyPlant model becomes
    its :class:`MultibodyLinearizingController`."""
    if isinstance(model, LinearizingController):
        return model
    if isinstance(model, MultibodyPlant):
        return MultibodyLinearizingController(model)
    raise ValueError(
        f"controller must be a LinearizingController or a MultibodyPlant model, got "
        f"{type(model).__name__}"
    )


def AsXiMap(xi: XiMap | np.ndarray) -> XiMap:
    """``xi`` itself if it is an XiMap; a matrix S becomes the linear map xi = S x."""
    return xi if isinstance(xi, XiMap) else LinearXiMap(xi)


def SetPlantState(plant: System, plant_context: Context, x: np.ndarray) -> None:
    """Set the plant's state to x in its own context: through the plant's
    ``SetPlantState(context, x)`` when it has internal states beyond x (the arm's
    actuators), else as its continuous state, or its discrete state if it has no
    continuous one (the desired linear system of a tracking run)."""
    if hasattr(plant, "SetPlantState"):
        plant.SetPlantState(plant_context, x)
    elif plant_context.num_continuous_states() == 0:
        plant_context.SetDiscreteState(x)
    else:
        plant_context.SetContinuousState(x)


def CheckPlantParameters(plant: System, parameters: np.ndarray | None) -> np.ndarray | None:
    """``parameters`` checked against the plant's numeric Context parameters (a read-only
    array), or None (the plant's defaults) as given.

    Raises:
        ValueError: if the values are of the wrong size or not finite.
    """
    return None if parameters is None else CheckContextParameters(plant, parameters)


def SetPlantParameters(
    plant: System, plant_context: Context, parameters: np.ndarray | None
) -> None:
    """Set the plant's numeric Context parameters to ``parameters`` in its own context
    (None: keep its defaults). Every diagram that holds a plant whose parameters live in
    the Context (a training diagram's worker, a tracking run's simulator, the Gym
    adapter) calls it on each context it makes, before the plant's state is set.

    Raises:
        ValueError: if the values are of the wrong size or not finite.
    """
    if parameters is not None:
        SetContextParameters(plant, plant_context, parameters)


def AddLinearizingLaw(
    builder: DiagramBuilder,
    controller: LinearizingController | MultibodyPlant,
    parameterization: Parameterization | None = None,
    theta: np.ndarray | None = None,
    name: str = "linearizing_law",
    blocks: str = "python",
) -> LinearizingLaw:
    """Add u_hat(x, v) = u_m(x, v) [+ Delta u_theta(x, v)] to ``builder``; inputs unconnected.

    Args:
        builder: the builder to add to.
        controller: the nominal linearizing controller (of the nominal model, or of the
            true plant for the ideal controller); a MultibodyPlant model is wrapped in a
            MultibodyLinearizingController.
        parameterization: the learned correction's family; ``None`` adds no correction.
        theta: default parameters of the correction.
        name: prefix of the added systems' names.
        blocks: ``"python"`` adds the controller itself; ``"drake"`` its C++ form
            (``MakeDrakeForm``) where it has one, with the same name and ports.
    """
    controller = AsController(controller)
    form = controller.MakeDrakeForm() if blocks == "drake" else None
    nominal = builder.AddNamedSystem(f"{name}/nominal", form or controller)
    if parameterization is None:
        return LinearizingLaw(controller, None, nominal.GetOutputPort("u"), nominal)
    correction = builder.AddNamedSystem(
        f"{name}/correction", LearnedCorrection(parameterization, theta)
    )
    m = parameterization.num_inputs
    adder = builder.AddNamedSystem(f"{name}/u_hat", Adder(2, m))
    builder.Connect(nominal.GetOutputPort("u"), adder.get_input_port(0))
    builder.Connect(correction.get_output_port(), adder.get_input_port(1))
    return LinearizingLaw(controller, correction, adder.get_output_port(), nominal)


def ConnectLawInputs(
    builder: DiagramBuilder, law: LinearizingLaw, x_port: OutputPort, v_port: OutputPort
) -> None:
    """Wire the state and virtual input into every block of the law."""
    for system in (law.nominal, law.correction):
        if system is not None:
            builder.Connect(x_port, system.GetInputPort("x"))
            builder.Connect(v_port, system.GetInputPort("v"))


def AddXi(builder: DiagramBuilder, xi_map: XiMap, x_port: OutputPort) -> OutputPort:
    """Add the block xi(x) fed by ``x_port``: a MatrixGain when xi is linear, else an
    :class:`OutputDerivatives` block. Returns its output port."""
    if xi_map.xi_matrix is not None:
        xi = builder.AddNamedSystem("xi", MatrixGain(np.asarray(xi_map.xi_matrix)))
        builder.Connect(x_port, xi.get_input_port())
        return xi.get_output_port()
    xi = builder.AddNamedSystem("xi", OutputDerivatives(xi_map))
    builder.Connect(x_port, xi.GetInputPort("x"))
    return xi.GetOutputPort("xi")


def CheckLoopSizes(
    plant: System,
    controller: LinearizingController,
    xi_map: XiMap,
    reference: ReferenceModel,
    parameterization: Parameterization | None,
) -> tuple[int, int]:
    """Check that plant, controller, xi map, reference model and correction agree: n
    states, m plant inputs (u, Delta u), q outputs (v, the reference model's inputs),
    1 <= q <= m.

    Returns:
        (n, m): the plant's numbers of states and inputs.

    Raises:
        ValueError: naming the first mismatch.
    """
    n = PlantStatePort(plant).size()
    m = PlantInputPort(plant).size()
    q = reference.num_inputs
    if (xi_map.num_xi, xi_map.num_states) != (reference.num_xi, n):
        shape = (xi_map.num_xi, xi_map.num_states)
        raise ValueError(
            f"xi map must be of shape ({reference.num_xi}, {n}) (xi size, states), got {shape}"
        )
    if q > m:
        raise ValueError(
            f"reference model has {q} inputs, plant has {m} actuators: feedback "
            "linearization needs at most as many outputs (the reference model's inputs) as "
            "plant inputs"
        )
    sizes = (controller.num_states, controller.num_inputs, controller.num_outputs)
    if sizes != (n, m, q):
        raise ValueError(
            f"controller is for (n, m, q) = {sizes} (states, inputs u, virtual inputs v), "
            f"plant and reference model have ({n}, {m}, {q})"
        )
    if parameterization is not None:
        p = parameterization
        sizes = (p.num_states, p.num_inputs, p.num_outputs)
        if sizes != (n, m, q):
            raise ValueError(
                f"parameterization is for (n, m, q) = {sizes} (states, Delta u, v), plant "
                f"and reference model have ({n}, {m}, {q})"
            )
    return n, m
