"""The tracking diagram: a reference followed through the linearized plant by an LQR law."""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder, EventStatus, LeafSystem, System
from pydrake.systems.primitives import LogVectorOutput, VectorLogSink, ZeroOrderHold

from fbl_drake.bases.parameterization import Parameterization
from fbl_drake.diagrams.linearizing_law import (
    AddLinearizingLaw,
    AddXi,
    AsController,
    AsXiMap,
    CheckLoopSizes,
    ConnectLawInputs,
    LinearizingLaw,
    PlantActuationPort,
    PlantStatePort,
    SetPlantState,
    at_effort_limits,
)
from fbl_drake.linearization.reference_chains import ReferenceModel
from fbl_drake.linearization.xi_map import XiMap
from fbl_drake.systems.linearizing_controller import LinearizingController
from fbl_drake.systems.lqr_tracking_law import LqrTrackingLaw

#: A plant state with an entry beyond this magnitude counts as diverged.
DIVERGENCE_BOUND = 1e6
#: Default smallest integrator step (s); error control wanting a smaller one means divergence.
MIN_STEP_SIZE = 1e-6


@dataclass
class TrackingDiagram:
    """The built tracking diagram and the handles a simulation needs."""

    diagram: Diagram
    plant: System
    law: LinearizingLaw
    tracking_law: LqrTrackingLaw
    reference_source: LeafSystem
    loggers: dict[str, VectorLogSink]
    reference: ReferenceModel
    xi_map: XiMap


@dataclass
class TrackingResult:
    """Outputs and desired outputs at the logged samples of one tracking run.

    Attributes:
        times: sample times, shape (N,).
        y: the outputs y_j (the y slots of xi), shape (N, q).
        y_desired: the desired outputs, shape (N, q).
        rms_error: sqrt of the mean of (y - y_desired)² over samples and the scored outputs
            (all by default; the quadrotor's position); ``inf`` if the run diverged.
        diverged: True if the state left the finite bound or the simulator failed; the
            arrays then hold the samples logged before the stop.
        u: the plant input held from each sample time, shape (N, q) (None if not logged).
        x: the plant states at the samples, shape (N, n) (what an animation draws).
    """

    times: np.ndarray
    y: np.ndarray
    y_desired: np.ndarray
    rms_error: float
    diverged: bool
    u: np.ndarray | None = None
    x: np.ndarray | None = None

    def error_norms(self, outputs: tuple[int, ...] | None = None) -> np.ndarray:
        """||y - y_desired||_2 over ``outputs`` (default: all) at each sample, shape (N,)."""
        scored = slice(None) if outputs is None else list(outputs)
        return np.linalg.norm(self.y[:, scored] - self.y_desired[:, scored], axis=1)

    def total_l2_error(
        self, outputs: tuple[int, ...] | None = None, start: float = -math.inf, stop=math.inf
    ) -> float:
        """The total l2 tracking error: the time integral of ||y - y_desired||_2 over
        ``outputs`` (default: all), by the samples' hold rule (each sample's norm times
        the sample period), over sample times in [start, stop); ``inf`` if the run
        diverged (the paper's Fig. 2b measure)."""
        if self.diverged:
            return math.inf
        if len(self.times) < 2:
            return 0.0
        period = float(self.times[1] - self.times[0])
        inside = (self.times >= start) & (self.times < stop)
        return float(np.sum(self.error_norms(outputs)[inside]) * period)

    def share_at_limits(self, limits: np.ndarray) -> float:
        """The share of control steps at which some input's magnitude reached ``limits``
        (nan if the inputs were not logged or no step ran)."""
        if self.u is None or len(self.u) == 0:
            return math.nan
        return float(np.mean(at_effort_limits(self.u, limits)))


def _check_reference_source(source: LeafSystem, num_xi: int, q: int) -> None:
    for name, size in (("xi_d", num_xi), ("feedforward", q)):
        if not source.HasOutputPort(name):
            raise ValueError(
                f"reference_source {source.get_name()!r} needs an output port {name!r} "
                f"(e.g. SinusoidReference, SquareWaveReference)"
            )
        actual = source.GetOutputPort(name).size()
        if actual != size:
            raise ValueError(f"reference_source port {name!r} has size {actual}, expected {size}")


def BuildTrackingDiagram(
    plant: System,
    controller: LinearizingController | MultibodyPlant,
    xi: XiMap | np.ndarray,
    reference: ReferenceModel,
    reference_source: LeafSystem,
    parameterization: Parameterization | None = None,
    theta: np.ndarray | None = None,
    state_cost: float = 10.0,
    input_cost: float = 1.0,
) -> TrackingDiagram:
    """Wire reference, LQR tracking law, linearizing law, hold and plant.

    v = feedforward - K (xi - xi_d) drives u_hat(x, v) = u_m(x, v) [+ Delta u_theta(x, v)],
    which a ZeroOrderHold of period ``reference.dt`` samples at t_k and holds in front of the
    continuous plant, so v_k is computed from xi(t_k) and the reference at t_k.

    Exported output ports: ``x`` (plant state), ``xi``, ``xi_d``, ``v``, ``u`` (held input).
    ``x``, ``xi_d`` and ``u`` are logged every dt (loggers ``"x"``, ``"xi_d"``, ``"u"``).

    Args:
        plant: the true (simulated) plant, continuous (as for BuildTrainingDiagram).
        controller: the nominal linearizing controller (of the true model for the ideal
            controller); a MultibodyPlant model is wrapped in a
            MultibodyLinearizingController.
        xi: xi(x) of the true plant: an XiMap, or a matrix S with xi = S x.
        reference: the sampled reference model (its dt is the hold period).
        reference_source: a system with outputs ``xi_d`` (|gamma|) and ``feedforward`` (q).
        parameterization: the learned correction's family; ``None`` adds no correction.
        theta: the correction's parameters (default: the parameterization's initial ones).
        state_cost: LQR weight of the tracking error.
        input_cost: LQR weight of the virtual input.

    Raises:
        ValueError: if sizes disagree, the reference source lacks a port, or a cost is not
            a finite number > 0.
    """
    controller, xi_map = AsController(controller), AsXiMap(xi)
    n, q = CheckLoopSizes(plant, controller, xi_map, reference, parameterization)
    _check_reference_source(reference_source, reference.num_xi, q)

    builder = DiagramBuilder()
    builder.AddNamedSystem("plant", plant)
    x_port = PlantStatePort(plant)
    xi_port = AddXi(builder, xi_map, x_port)
    source = builder.AddNamedSystem("reference", reference_source)
    tracking_law = builder.AddNamedSystem(
        "tracking_law", LqrTrackingLaw(reference, state_cost, input_cost)
    )
    builder.Connect(xi_port, tracking_law.GetInputPort("xi"))
    builder.Connect(source.GetOutputPort("xi_d"), tracking_law.GetInputPort("xi_d"))
    builder.Connect(source.GetOutputPort("feedforward"), tracking_law.GetInputPort("feedforward"))
    law = AddLinearizingLaw(builder, controller, parameterization, theta)
    ConnectLawInputs(builder, law, x_port, tracking_law.GetOutputPort("v"))
    zoh = builder.AddNamedSystem("zoh", ZeroOrderHold(reference.dt, q))
    builder.Connect(law.u_hat.get_output_port(0), zoh.get_input_port())
    builder.Connect(zoh.get_output_port(), PlantActuationPort(plant))

    signals = {
        "x": x_port,
        "xi": xi_port,
        "xi_d": source.GetOutputPort("xi_d"),
        "v": tracking_law.GetOutputPort("v"),
        "u": zoh.get_output_port(),
    }
    loggers = {}
    for name, port in signals.items():
        builder.ExportOutput(port, name)
        if name in ("x", "xi_d", "u"):
            loggers[name] = LogVectorOutput(port, builder, reference.dt)
            loggers[name].set_name(f"log_{name}")
    diagram = builder.Build()
    diagram.set_name("tracking_diagram")
    return TrackingDiagram(
        diagram, plant, law, tracking_law, reference_source, loggers, reference, xi_map
    )


def _check_positive(name: str, value: float) -> float:
    is_number = isinstance(value, numbers.Real) and not isinstance(value, bool)
    if not (is_number and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


def SimulateTracking(
    tracking: TrackingDiagram,
    x0: np.ndarray,
    duration: float,
    *,
    min_step_size: float = MIN_STEP_SIZE,
    rms_outputs: tuple[int, ...] | None = None,
) -> TrackingResult:
    """Simulate the tracking diagram from plant state ``x0`` for ``duration`` seconds.

    The run stops early, and is marked diverged with ``rms_error = inf``, when the plant
    state becomes non-finite or exceeds ``DIVERGENCE_BOUND`` in magnitude, or when the
    simulator raises a RuntimeError. The integrator's error control may not take steps below
    ``min_step_size`` (it raises instead): a plant spun up by a badly wrong model otherwise
    creeps along at nanosecond steps for minutes before its state reaches the bound.

    Args:
        tracking: a diagram from :func:`BuildTrackingDiagram`.
        x0: the initial plant state, size n, finite.
        duration: the simulated time (s, finite, > 0).
        min_step_size: the smallest integrator step (s) of a run that has not diverged;
            healthy runs at dt = 0.05 take steps of 1e-4 s and more.
        rms_outputs: the outputs whose error ``rms_error`` measures (default: all).

    Returns:
        The outputs and desired outputs at the logged samples and their RMS error.

    Raises:
        ValueError: if ``x0`` has the wrong size or is not finite, or ``duration`` or
            ``min_step_size`` is not a finite number > 0.
    """
    plant, diagram = tracking.plant, tracking.diagram
    n = tracking.xi_map.num_states
    x0_array = np.asarray(x0, float)
    if x0_array.shape != (n,):
        raise ValueError(f"x0 must have {n} entries, got shape {x0_array.shape}: {x0!r}")
    if not np.all(np.isfinite(x0_array)):
        raise ValueError(f"x0 must be finite, got {x0!r}")
    duration = _check_positive("duration", duration)
    min_step_size = _check_positive("min_step_size", min_step_size)

    simulator = Simulator(diagram)
    integrator = simulator.get_mutable_integrator()
    integrator.set_requested_minimum_step_size(min_step_size)
    integrator.set_throw_on_minimum_step_size_violation(True)
    context = simulator.get_mutable_context()
    SetPlantState(plant, plant.GetMyMutableContextFromRoot(context), x0_array)
    diverged = False

    x_port = PlantStatePort(plant)

    def monitor(root_context) -> EventStatus:
        nonlocal diverged
        x = x_port.Eval(plant.GetMyContextFromRoot(root_context))
        if not np.all(np.isfinite(x)) or np.max(np.abs(x)) > DIVERGENCE_BOUND:
            diverged = True
            return EventStatus.ReachedTermination(diagram, "plant state diverged")
        return EventStatus.Succeeded()

    simulator.set_monitor(monitor)
    try:
        simulator.Initialize()
        simulator.AdvanceTo(duration)
    except RuntimeError:
        diverged = True

    x_log = tracking.loggers["x"].FindLog(context)
    xi_d_log = tracking.loggers["xi_d"].FindLog(context)
    num = min(x_log.num_samples(), xi_d_log.num_samples())
    y_slots = tracking.reference.y_slots
    times = x_log.sample_times()[:num]
    x = x_log.data()[:, :num].T
    y = tracking.xi_map.xi(x)[:, y_slots]
    y_desired = xi_d_log.data()[y_slots, :num].T
    # Logged inputs are one sample late (the value held over the previous interval).
    u = tracking.loggers["u"].FindLog(context).data().T[1 : num + 1]
    if diverged or not np.all(np.isfinite(y)):
        return TrackingResult(times, y, y_desired, math.inf, True, u, x)
    scored = slice(None) if rms_outputs is None else list(rms_outputs)
    rms_error = float(np.sqrt(np.mean((y[:, scored] - y_desired[:, scored]) ** 2)))
    return TrackingResult(times, y, y_desired, rms_error, False, u, x)
