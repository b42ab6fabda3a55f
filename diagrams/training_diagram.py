"""The training diagram (the paper's Fig. 1): plant, linearizing law, hold, loss."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import (
    Adder,
    LogVectorOutput,
    MatrixGain,
    VectorLogSink,
    ZeroOrderHold,
)

from fbl_drake.bases.parameterization import Parameterization
from fbl_drake.linearization.reference_chains import ReferenceModel
from fbl_drake.systems.learned_correction import LearnedCorrection
from fbl_drake.systems.loss_logger import LossLogger
from fbl_drake.systems.multibody_linearizing_controller import MultibodyLinearizingController
from fbl_drake.systems.sample_sequence_source import SampleSequenceSource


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


@dataclass
class TrainingDiagram:
    """The built training diagram and the handles a rollout needs."""

    diagram: Diagram
    plant: MultibodyPlant
    law: LinearizingLaw
    virtual_input: SampleSequenceSource
    exploration_noise: SampleSequenceSource
    loggers: dict[str, VectorLogSink]
    reference: ReferenceModel
    num_steps: int


def build_training_diagram(
    plant: MultibodyPlant,
    model: MultibodyPlant,
    xi_selector: np.ndarray,
    reference: ReferenceModel,
    num_steps: int,
    parameterization: Parameterization | None = None,
    theta: np.ndarray | None = None,
) -> TrainingDiagram:
    """Wire the sampled-data learning loop of the paper's section III-B.

    u_k = u_hat(x_k, v_k) + w_k is held over [t_k, t_{k+1}) by a ZeroOrderHold in front of
    the continuous plant; the LossLogger emits l_k at t_{k+1}. Virtual inputs v_k and noise
    w_k are played back from tables in the Context, so one diagram serves every rollout.

    Exported output ports: ``x`` (plant state), ``xi``, ``u_hat``, ``u`` (held input),
    ``loss``.

    Args:
        plant: the true (simulated) plant, finalized, continuous.
        model: the model the nominal linearizing controller is built from.
        xi_selector: S with xi = S x.
        reference: the sampled reference model (its dt is the hold period).
        num_steps: samples per rollout N (>= 1).
        parameterization: the learned correction's family; ``None`` trains nothing.
        theta: the correction's default parameters (default: the family's initial ones).

    Raises:
        ValueError: if sizes disagree or ``num_steps`` < 1.
    """
    if isinstance(num_steps, bool) or not isinstance(num_steps, int | np.integer) or num_steps < 1:
        raise ValueError(f"num_steps must be >= 1, got {num_steps}")
    n, q, dt = plant.num_multibody_states(), plant.num_actuators(), reference.dt
    xi_selector = np.asarray(xi_selector, float)
    if xi_selector.shape != (reference.num_xi, n):
        raise ValueError(
            f"xi_selector must have shape ({reference.num_xi}, {n}), got {xi_selector.shape}"
        )
    if reference.num_inputs != q:
        raise ValueError(
            f"reference model has {reference.num_inputs} inputs, plant has {q} actuators"
        )
    if parameterization is not None and (
        parameterization.num_states,
        parameterization.num_inputs,
    ) != (n, q):
        raise ValueError(
            f"parameterization is for (n, q) = ({parameterization.num_states}, "
            f"{parameterization.num_inputs}), plant has ({n}, {q})"
        )

    builder = DiagramBuilder()
    builder.AddNamedSystem("plant", plant)
    xi = builder.AddNamedSystem("xi", MatrixGain(xi_selector))
    builder.Connect(plant.get_state_output_port(), xi.get_input_port())
    v_source = builder.AddNamedSystem("virtual_input", SampleSequenceSource(q, num_steps, dt))
    w_source = builder.AddNamedSystem("exploration_noise", SampleSequenceSource(q, num_steps, dt))
    law = AddLinearizingLaw(builder, model, parameterization, theta)
    ConnectLawInputs(builder, law, plant.get_state_output_port(), v_source.get_output_port())
    u = builder.AddNamedSystem("u", Adder(2, q))
    builder.Connect(law.u_hat.get_output_port(0), u.get_input_port(0))
    builder.Connect(w_source.get_output_port(), u.get_input_port(1))
    zoh = builder.AddNamedSystem("zoh", ZeroOrderHold(dt, q))
    builder.Connect(u.get_output_port(), zoh.get_input_port())
    builder.Connect(zoh.get_output_port(), plant.get_actuation_input_port())
    loss = builder.AddNamedSystem("loss", LossLogger(reference))
    builder.Connect(xi.get_output_port(), loss.GetInputPort("xi"))
    builder.Connect(v_source.get_output_port(), loss.GetInputPort("v"))

    signals = {
        "x": plant.get_state_output_port(),
        "xi": xi.get_output_port(),
        "u_hat": law.u_hat.get_output_port(0),
        "u": zoh.get_output_port(),
        "loss": loss.get_output_port(),
    }
    loggers = {}
    for name, port in signals.items():
        builder.ExportOutput(port, name)
        if name != "xi":
            loggers[name] = LogVectorOutput(port, builder, dt)
            loggers[name].set_name(f"log_{name}")
    diagram = builder.Build()
    diagram.set_name("training_diagram")
    return TrainingDiagram(diagram, plant, law, v_source, w_source, loggers, reference, num_steps)
