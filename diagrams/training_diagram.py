"""The training diagram (the paper's Fig. 1): plant, linearizing law, hold, loss."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Context, Diagram, DiagramBuilder, OutputPort, System
from pydrake.systems.primitives import (
    Adder,
    LogVectorOutput,
    Multiplexer,
    VectorLogSink,
    ZeroOrderHold,
)

from fbl_drake import checks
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
from fbl_drake.systems.held_table_source import HeldTableSource
from fbl_drake.systems.linearizing_controller import LinearizingController
from fbl_drake.systems.loss_logger import LossLogger
from fbl_drake.systems.loss_residual import LossResidual
from fbl_drake.systems.sample_sequence_source import SampleSequenceSource

#: The forms of the training diagram's blocks: ``python``, the readable reference
#: (LeafSystems in Python), or ``drake``: the tables, the loss and the nominal law
#: built of Drake's C++ parts where they do the block's job (the learned
#: correction stays Python, called once per hold). This builder's default is ``python``;
#: ``LinearizationProblem`` and ``workers.blocks`` default to ``drake``.
BLOCK_FORMS = ("python", "drake")


@dataclass
class TrainingDiagram:
    """The built training diagram and the handles a rollout needs; ``plant_parameters``
    (None: the plant's defaults) are the numeric Context parameters every context of
    the diagram gives the plant (``SetPlantParameters``); ``blocks`` the blocks' forms
    (:data:`BLOCK_FORMS`)."""

    diagram: Diagram
    plant: System
    law: LinearizingLaw
    virtual_input: SampleSequenceSource | HeldTableSource
    exploration_noise: SampleSequenceSource | HeldTableSource
    loggers: dict[str, VectorLogSink]
    reference: ReferenceModel
    num_steps: int
    xi_map: XiMap
    plant_parameters: np.ndarray | None = None
    loss: LossLogger | LossResidual | None = None
    blocks: str = "python"
    log_rows: dict[str, slice] | None = None

    def LoggedSignals(self, context: Context) -> dict[str, np.ndarray]:
        """The logs of ``context``, read once: ``x``, ``u_hat``, ``u`` as (samples, size)
        and ``loss`` as (samples,). Samples are at t_0, t_1, ...: x_k at t_k, the held u_k
        and l_k at t_{k+1}; row k of ``u_hat`` is u_hat(x_k, v_k) in both forms (the
        Python form logs u_hat at t_k; the C++ form a hold of it, sampled at t_k and
        logged at t_{k+1}, so the law is evaluated once per hold and not in
        ``Initialize`` or at t_N, and a failed step's u_hat is not logged). Each signal
        has its own logger, or its rows of the C++ form's one logger (``log_rows``)."""
        if self.log_rows is None:
            logs = {name: self.loggers[name].FindLog(context).data() for name in self.loggers}
        else:
            data = self.loggers["signals"].FindLog(context).data()
            logs = {name: data[rows] for name, rows in self.log_rows.items()}
        u_hat = logs["u_hat"].T
        return {
            "x": logs["x"].T,
            "u_hat": u_hat[1:] if self.blocks == "drake" else u_hat,
            "u": logs["u"].T,
            "loss": self.loss.Losses(logs["loss"]),
        }

    def LoggedLosses(self, context: Context) -> np.ndarray:
        """l at each sample the loss log of ``context`` holds (t_0, t_1, ...; l_k at
        t_{k+1}), whichever form the loss block has."""
        return self.LoggedSignals(context)["loss"]


def _AddLoggers(
    builder: DiagramBuilder, signals: dict[str, OutputPort], dt: float, drake: bool
) -> tuple[dict[str, VectorLogSink], dict[str, slice] | None]:
    """Export every signal and log all but xi every dt: a logger each (the Python form),
    or (``drake``) u_hat through a ZeroOrderHold (sampled at t_k, logged at t_{k+1}, so
    that logging never evaluates the law: at t_0 in ``Initialize``, at t_N) and every
    signal through one ``Multiplexer`` into one logger, whose rows of each are returned."""
    logged = {}
    for name, port in signals.items():
        builder.ExportOutput(port, name)
        if name == "xi":
            continue
        if name == "u_hat" and drake:
            hold = builder.AddNamedSystem("u_hat_hold", ZeroOrderHold(dt, port.size()))
            builder.Connect(port, hold.get_input_port())
            port = hold.get_output_port()
        logged[name] = port
    if not drake:
        loggers = {name: LogVectorOutput(port, builder, dt) for name, port in logged.items()}
        for name, logger in loggers.items():
            logger.set_name(f"log_{name}")
        return loggers, None
    sizes = [port.size() for port in logged.values()]
    stack = builder.AddNamedSystem("logged_signals", Multiplexer(sizes))
    for i, port in enumerate(logged.values()):
        builder.Connect(port, stack.get_input_port(i))
    logger = LogVectorOutput(stack.get_output_port(), builder, dt)
    logger.set_name("log_signals")
    ends = np.cumsum([0, *sizes])
    rows = {name: slice(ends[i], ends[i + 1]) for i, name in enumerate(logged)}
    return {"signals": logger}, rows


def BuildTrainingDiagram(
    plant: System,
    controller: LinearizingController | MultibodyPlant,
    xi: XiMap | np.ndarray,
    reference: ReferenceModel,
    num_steps: int,
    parameterization: Parameterization | None = None,
    theta: np.ndarray | None = None,
    plant_parameters: np.ndarray | None = None,
    blocks: str = "python",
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
        blocks: ``"python"`` (LeafSystems in Python) or ``"drake"``: the v and w tables
            as HeldTableSources, the loss as a LossResidual (the exported and logged
            ``loss`` is then the residual, squared by ``TrainingDiagram.LoggedLosses``),
            the nominal law in its C++ form where it has one (``MakeDrakeForm``;
            a derived xi(x) stays Python: Drake's SymbolicVectorSystem of it cost more,
            docs/double_pendulum.md), and u_hat logged through a hold (``LoggedSignals``); the
            same rollouts to round-off.

    Raises:
        ValueError: if sizes disagree, ``num_steps`` < 1, ``plant_parameters`` are
            of the wrong size or not finite, or ``blocks`` is unknown.
    """
    if isinstance(num_steps, bool) or not isinstance(num_steps, int | np.integer) or num_steps < 1:
        raise ValueError(f"num_steps must be >= 1, got {num_steps}")
    checks.one_of("blocks", blocks, BLOCK_FORMS)
    controller, xi_map = AsController(controller), AsXiMap(xi)
    n, m = CheckLoopSizes(plant, controller, xi_map, reference, parameterization)
    plant_parameters = CheckPlantParameters(plant, plant_parameters)
    q, dt = reference.num_inputs, reference.dt

    builder = DiagramBuilder()
    builder.AddNamedSystem("plant", plant)
    x_port = PlantStatePort(plant)
    xi_port = AddXi(builder, xi_map, x_port)
    table = HeldTableSource if blocks == "drake" else SampleSequenceSource
    v_source = builder.AddNamedSystem("virtual_input", table(q, num_steps, dt))
    w_source = builder.AddNamedSystem("exploration_noise", table(m, num_steps, dt))
    v_port, w_port = v_source.get_output_port(), w_source.get_output_port()
    law = AddLinearizingLaw(builder, controller, parameterization, theta, blocks=blocks)
    ConnectLawInputs(builder, law, x_port, v_port)
    u = builder.AddNamedSystem("u", Adder(2, m))
    builder.Connect(law.u_hat, u.get_input_port(0))
    builder.Connect(w_port, u.get_input_port(1))
    zoh = builder.AddNamedSystem("zoh", ZeroOrderHold(dt, m))
    builder.Connect(u.get_output_port(), zoh.get_input_port())
    builder.Connect(zoh.get_output_port(), PlantInputPort(plant))
    loss = builder.AddNamedSystem(
        "loss", LossResidual(reference) if blocks == "drake" else LossLogger(reference)
    )
    builder.Connect(xi_port, loss.GetInputPort("xi"))
    builder.Connect(v_port, loss.GetInputPort("v"))

    signals = {
        "x": x_port,
        "xi": xi_port,
        "u_hat": law.u_hat,
        "u": zoh.get_output_port(),
        "loss": loss.get_output_port(),
    }

    loggers, log_rows = _AddLoggers(builder, signals, dt, drake=blocks == "drake")
    diagram = builder.Build()
    diagram.set_name("training_diagram")
    handles = (diagram, plant, law, v_source, w_source, loggers, reference, num_steps, xi_map)
    return TrainingDiagram(*handles, plant_parameters, loss, blocks, log_rows)
