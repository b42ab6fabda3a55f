"""The training diagram (the paper's Fig. 1): plant, linearizing law, hold, loss."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Diagram, DiagramBuilder, System
from pydrake.systems.primitives import Adder, LogVectorOutput, VectorLogSink, ZeroOrderHold

from fbl_drake.bases.parameterization import Parameterization
from fbl_drake.diagrams.linearizing_law import (
    AddLinearizingLaw,
    AddXi,
    AsController,
    AsXiMap,
    CheckLoopSizes,
    CheckPlantParameters,
    ConnectLawInputs,
    LinearizingLaw,
)
from fbl_drake.linearization.reference_chains import ReferenceModel
from fbl_drake.linearization.xi_map import XiMap
from fbl_drake.plant_interface import PlantInputPort, PlantStatePort
from fbl_drake.systems.linearizing_controller import LinearizingController
from fbl_drake.systems.loss_logger import LossLogger
from fbl_drake.systems.sample_sequence_source import SampleSequenceSource


@dataclass
class TrainingDiagram:
    """The built training diagram and the handles a rollout needs; ``plant_parameters``
    (None: the plant's defaults) are the numeric Context parameters every context of
    the diagram gives the plant (``SetPlantParameters``)."""

    diagram: Diagram
    plant: System
    law: LinearizingLaw
    virtual_input: SampleSequenceSource
    exploration_noise: SampleSequenceSource
    loggers: dict[str, VectorLogSink]
    reference: ReferenceModel
    num_steps: int
    xi_map: XiMap
    plant_parameters: np.ndarray | None = None


def BuildTrainingDiagram(
    plant: System,
    controller: LinearizingController | MultibodyPlant,
    xi: XiMap | np.ndarray,
    reference: ReferenceModel,
    num_steps: int,
    parameterization: Parameterization | None = None,
    theta: np.ndarray | None = None,
    plant_parameters: np.ndarray | None = None,
) -> TrainingDiagram:
    """Wire the sampled-data learning loop of the paper's section III-B.

    u_k = u_hat(x_k, v_k) + w_k (m plant inputs; v_k has q <= m entries) is held over [t_k, t_{k+1}) by a ZeroOrderHold in front of
    the continuous plant; the LossLogger emits l_k at t_{k+1}. Virtual inputs v_k and noise
    w_k are played back from tables in the Context, so one diagram serves every rollout.

    Exported output ports: ``x`` (plant state), ``xi``, ``u_hat``, ``u`` (held input),
    ``loss``.

    Args:
        plant: the true (simulated) plant, continuous: a MultibodyPlant, or any System
            with an input port ``u`` and its state on an output port ``x``.
        controller: the nominal linearizing controller (a LinearizingController; a
            MultibodyPlant model is wrapped in a MultibodyLinearizingController).
        xi: xi(x) of the true plant: an XiMap, or a matrix S with xi = S x.
        reference: the sampled reference model (its dt is the hold period).
        num_steps: samples per rollout N (>= 1).
        parameterization: the learned correction's family; ``None`` trains nothing.
        theta: the correction's default parameters (default: the family's initial ones).
        plant_parameters: the plant's numeric Context parameters, for a plant that keeps
            them there (Drake's ``PendulumPlant``); None: its defaults.

    Raises:
        ValueError: if sizes disagree, ``num_steps`` < 1, or ``plant_parameters`` are
            of the wrong size or not finite.
    """
    if isinstance(num_steps, bool) or not isinstance(num_steps, int | np.integer) or num_steps < 1:
        raise ValueError(f"num_steps must be >= 1, got {num_steps}")
    controller, xi_map = AsController(controller), AsXiMap(xi)
    n, m = CheckLoopSizes(plant, controller, xi_map, reference, parameterization)
    plant_parameters = CheckPlantParameters(plant, plant_parameters)
    q, dt = reference.num_inputs, reference.dt

    builder = DiagramBuilder()
    builder.AddNamedSystem("plant", plant)
    x_port = PlantStatePort(plant)
    xi_port = AddXi(builder, xi_map, x_port)
    v_source = builder.AddNamedSystem("virtual_input", SampleSequenceSource(q, num_steps, dt))
    w_source = builder.AddNamedSystem("exploration_noise", SampleSequenceSource(m, num_steps, dt))
    v_port, w_port = v_source.GetOutputPort("y"), w_source.GetOutputPort("y")
    law = AddLinearizingLaw(builder, controller, parameterization, theta)
    ConnectLawInputs(builder, law, x_port, v_port)
    u = builder.AddNamedSystem("u", Adder(2, m))
    builder.Connect(law.u_hat, u.get_input_port(0))
    builder.Connect(w_port, u.get_input_port(1))
    zoh = builder.AddNamedSystem("zoh", ZeroOrderHold(dt, m))
    builder.Connect(u.get_output_port(), zoh.get_input_port())
    builder.Connect(zoh.get_output_port(), PlantInputPort(plant))
    loss = builder.AddNamedSystem("loss", LossLogger(reference))
    builder.Connect(xi_port, loss.GetInputPort("xi"))
    builder.Connect(v_port, loss.GetInputPort("v"))

    signals = {
        "x": x_port,
        "xi": xi_port,
        "u_hat": law.u_hat,
        "u": zoh.get_output_port(),
        "loss": loss.GetOutputPort("loss"),
    }

    loggers = {}
    for name, port in signals.items():
        builder.ExportOutput(port, name)
        if name != "xi":
            loggers[name] = LogVectorOutput(port, builder, dt)
            loggers[name].set_name(f"log_{name}")
    diagram = builder.Build()
    diagram.set_name("training_diagram")
    handles = (diagram, plant, law, v_source, w_source, loggers, reference, num_steps, xi_map)
    return TrainingDiagram(*handles, plant_parameters)
