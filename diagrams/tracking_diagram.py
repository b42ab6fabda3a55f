"""The tracking diagram: a reference followed through the linearized plant by an LQR law."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import (
    Context,
    Diagram,
    DiagramBuilder,
    EventStatus,
    LeafSystem,
    OutputPort,
    System,
)
from pydrake.systems.primitives import LinearSystem, LogVectorOutput, VectorLogSink, ZeroOrderHold

from fbl_drake import checks
from fbl_drake.bases.parameterization import Parameterization
from fbl_drake.diagrams.internal_states import InternalStates, InternalStateStop
from fbl_drake.diagrams.linearizing_law import (
    AddLinearizingLaw,
    AddXi,
    AsController,
    AsXiMap,
    CheckLoopSizes,
    CheckPlantParameters,
    ConnectLawInputs,
    LinearizingLaw,
    SetPlantParameters,
    SetPlantState,
)
from fbl_drake.diagrams.simulation import (
    MIN_STEP_SIZE,
    STATE_BOUND,
    AdvanceDiverges,
    ConfigureSimulator,
)
from fbl_drake.linearization.reference_chains import ReferenceModel
from fbl_drake.linearization.xi_map import LinearXiMap, XiMap
from fbl_drake.plant_interface import PlantInputPort, PlantStatePort
from fbl_drake.plants.plant_factory import at_effort_limits
from fbl_drake.systems.linearizing_controller import LinearizingController
from fbl_drake.systems.lqr_tracking_law import LqrTrackingLaw

#: The signals every tracking diagram logs every dt (``u`` only where there is a plant input).
LOGGED = ("x", "xi_d", "u")


@dataclass
class TrackingDiagram:
    """The built tracking diagram and the handles a simulation needs.

    ``plant`` is the simulated system: the true plant, or (from
    :func:`BuildLinearTrackingDiagram`) the desired linear system itself, which has no
    linearizing law (``law`` None) and whose state is xi.
    """

    diagram: Diagram
    plant: System
    law: LinearizingLaw | None
    tracking_law: LqrTrackingLaw
    reference_source: LeafSystem
    loggers: dict[str, VectorLogSink]
    reference: ReferenceModel
    xi_map: XiMap
    #: The plant's numeric Context parameters each run sets (None: its defaults).
    plant_parameters: np.ndarray | None = None


def _scored(outputs: tuple[int, ...] | None) -> slice | list[int]:
    return slice(None) if outputs is None else list(outputs)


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
        u: the plant input held from each sample time, shape (N, q) (None if not logged:
            the desired linear system has none).
        x: the simulated system's states at the samples, shape (N, n) (what an animation
            draws; the desired linear system's state is xi).
        internal_ranges: each internal state's (min, max) over the run, by name, for an
            underactuated plant (``PlantFactory.internal_states``; None: it has none).
        stop: why the run stopped early, when an internal state left its bound (None: it
            did not); such a run is not diverged, but its ``rms_error`` is ``inf`` as it
            did not finish.
    """

    times: np.ndarray
    y: np.ndarray
    y_desired: np.ndarray
    rms_error: float
    diverged: bool
    u: np.ndarray | None = None
    x: np.ndarray | None = None
    internal_ranges: dict[str, tuple[float, float]] | None = None
    stop: InternalStateStop | None = None

    @property
    def stopped(self) -> bool:
        """True if the run stopped because an internal state left its bound."""
        return self.stop is not None

    def to_dict(self) -> dict[str, object]:
        """The run's figures as JSON-ready values: ``rms_error``, ``diverged``, ``stopped``
        (the stop's message, or None), ``stop`` (its details) and ``internal_ranges``
        (name: [min, max]) where the plant has internal states."""
        figures: dict[str, object] = {
            "rms_error": self.rms_error,
            "diverged": self.diverged,
            "stopped": None if self.stop is None else self.stop.message(),
        }
        if self.stop is not None:
            figures["stop"] = self.stop.to_dict()
        if self.internal_ranges is not None:
            figures["internal_ranges"] = {n: list(r) for n, r in self.internal_ranges.items()}
        return figures

    @classmethod
    def from_samples(
        cls,
        times: np.ndarray,
        y: np.ndarray,
        y_desired: np.ndarray,
        outputs: tuple[int, ...] | None = None,
        diverged: bool = False,
        u: np.ndarray | None = None,
        x: np.ndarray | None = None,
        internal_ranges: dict[str, tuple[float, float]] | None = None,
        stop: InternalStateStop | None = None,
    ) -> TrackingResult:
        """The result of these samples, its ``rms_error`` over ``outputs`` (default: all);
        a run that diverged, or whose outputs are not finite, is marked diverged with
        ``rms_error = inf``; a run that ``stop`` ended has ``rms_error = inf`` too."""
        extra = {"internal_ranges": internal_ranges, "stop": stop}
        if diverged or not np.all(np.isfinite(y)):
            return cls(times, y, y_desired, math.inf, True, u, x, **extra)
        if stop is not None:
            return cls(times, y, y_desired, math.inf, False, u, x, **extra)
        scored = _scored(outputs)
        rms_error = float(np.sqrt(np.mean((y[:, scored] - y_desired[:, scored]) ** 2)))
        return cls(times, y, y_desired, rms_error, False, u, x, **extra)

    def error_norms(self, outputs: tuple[int, ...] | None = None) -> np.ndarray:
        """||y - y_desired||_2 over ``outputs`` (default: all) at each sample, shape (N,)."""
        scored = _scored(outputs)
        return np.linalg.norm(self.y[:, scored] - self.y_desired[:, scored], axis=1)

    def total_l2_error(
        self, outputs: tuple[int, ...] | None = None, start: float = -math.inf, stop=math.inf
    ) -> float:
        """The total l2 tracking error: the time integral of ||y - y_desired||_2 over
        ``outputs`` (default: all), by the samples' hold rule (each sample's norm times
        the sample period), over sample times in [start, stop); ``inf`` if the run
        diverged or stopped (the paper's Fig. 2b measure)."""
        if self.diverged or self.stopped:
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


def _AddTrackingLaw(
    builder: DiagramBuilder,
    reference: ReferenceModel,
    reference_source: LeafSystem,
    xi_port: OutputPort,
    state_cost: float,
    input_cost: float,
) -> tuple[LeafSystem, LqrTrackingLaw]:
    """Add the reference source and the LQR tracking law fed by it and ``xi_port``."""
    _check_reference_source(reference_source, reference.num_xi, reference.num_inputs)
    source = builder.AddNamedSystem("reference", reference_source)
    tracking_law = builder.AddNamedSystem(
        "tracking_law", LqrTrackingLaw(reference, state_cost, input_cost)
    )
    builder.Connect(xi_port, tracking_law.GetInputPort("xi"))
    builder.Connect(source.GetOutputPort("xi_d"), tracking_law.GetInputPort("xi_d"))
    builder.Connect(source.GetOutputPort("feedforward"), tracking_law.GetInputPort("feedforward"))
    return source, tracking_law


def _ExportAndLog(
    builder: DiagramBuilder, signals: dict[str, OutputPort], dt: float
) -> dict[str, VectorLogSink]:
    """Export every signal under its name and log those of :data:`LOGGED` every ``dt``."""
    loggers = {}
    for name, port in signals.items():
        builder.ExportOutput(port, name)
        if name in LOGGED:
            loggers[name] = LogVectorOutput(port, builder, dt)
            loggers[name].set_name(f"log_{name}")
    return loggers


def _BuildLogged(
    builder: DiagramBuilder, name: str, signals: dict[str, OutputPort], dt: float
) -> tuple[Diagram, dict[str, VectorLogSink]]:
    """The diagram ``name``, built with every signal exported and those of :data:`LOGGED`
    logged every ``dt``, and its loggers."""
    loggers = _ExportAndLog(builder, signals, dt)
    diagram = builder.Build()
    diagram.set_name(name)
    return diagram, loggers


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
    plant_parameters: np.ndarray | None = None,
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
        plant_parameters: the plant's numeric Context parameters, for a plant that keeps
            them there (as for BuildTrainingDiagram); None: its defaults.

    Raises:
        ValueError: if sizes disagree, the reference source lacks a port, a cost is not
            a finite number > 0, or ``plant_parameters`` do not fit the plant.
    """
    controller, xi_map = AsController(controller), AsXiMap(xi)
    _, q = CheckLoopSizes(plant, controller, xi_map, reference, parameterization)
    plant_parameters = CheckPlantParameters(plant, plant_parameters)

    builder = DiagramBuilder()
    builder.AddNamedSystem("plant", plant)
    x_port = PlantStatePort(plant)
    xi_port = AddXi(builder, xi_map, x_port)
    source, tracking_law = _AddTrackingLaw(
        builder, reference, reference_source, xi_port, state_cost, input_cost
    )
    v_port = tracking_law.GetOutputPort("v")
    law = AddLinearizingLaw(builder, controller, parameterization, theta)
    ConnectLawInputs(builder, law, x_port, v_port)
    zoh = builder.AddNamedSystem("zoh", ZeroOrderHold(reference.dt, q))
    builder.Connect(law.u_hat, zoh.get_input_port())
    builder.Connect(zoh.get_output_port(), PlantInputPort(plant))
    signals = {
        "x": x_port,
        "xi": xi_port,
        "xi_d": source.GetOutputPort("xi_d"),
        "v": v_port,
        "u": zoh.get_output_port(),
    }
    diagram, loggers = _BuildLogged(builder, "tracking_diagram", signals, reference.dt)
    return TrackingDiagram(
        diagram,
        plant,
        law,
        tracking_law,
        reference_source,
        loggers,
        reference,
        xi_map,
        plant_parameters,
    )


def BuildLinearTrackingDiagram(
    reference: ReferenceModel,
    reference_source: LeafSystem,
    state_cost: float = 10.0,
    input_cost: float = 1.0,
) -> TrackingDiagram:
    """The desired linear system under the same tracking law: what a perfectly linearized
    plant does (the paper's Fig. 2b "desired linear system").

    The sampled chain of integrators xi_{k+1} = Abar xi_k + Bbar v_k is Drake's discrete
    ``LinearSystem`` (period ``reference.dt``, output xi), fed by the LQR law of
    :func:`BuildTrackingDiagram`; its state is xi, so the diagram's ``xi_map`` is the
    identity. Exported output ports: ``x`` (= ``xi``), ``xi``, ``xi_d``, ``v``; ``x`` and
    ``xi_d`` are logged every dt.

    Args:
        reference: the sampled reference model (Abar, Bbar, dt).
        reference_source: a system with outputs ``xi_d`` (|gamma|) and ``feedforward`` (q).
        state_cost: LQR weight of the tracking error.
        input_cost: LQR weight of the virtual input.

    Raises:
        ValueError: if the reference source lacks a port or has the wrong sizes, or a cost
            is not a finite number > 0.
    """
    n, q = reference.num_xi, reference.num_inputs
    builder = DiagramBuilder()
    chain = builder.AddNamedSystem(
        "linear_system",
        LinearSystem(
            np.asarray(reference.Abar),
            np.asarray(reference.Bbar),
            np.eye(n),
            np.zeros((n, q)),
            reference.dt,
        ),
    )
    xi_port = chain.get_output_port()
    source, tracking_law = _AddTrackingLaw(
        builder, reference, reference_source, xi_port, state_cost, input_cost
    )
    v_port = tracking_law.GetOutputPort("v")
    builder.Connect(v_port, chain.get_input_port())
    signals = {"x": xi_port, "xi": xi_port, "xi_d": source.GetOutputPort("xi_d"), "v": v_port}
    diagram, loggers = _BuildLogged(builder, "linear_tracking_diagram", signals, reference.dt)
    return TrackingDiagram(
        diagram,
        plant=chain,  # the simulated system is the linear one itself
        law=None,
        tracking_law=tracking_law,
        reference_source=reference_source,
        loggers=loggers,
        reference=reference,
        xi_map=LinearXiMap(np.eye(n)),  # its state is xi
    )


class _DivergenceMonitor:
    """A Simulator monitor that ends the run once the plant state is non-finite or beyond
    :data:`STATE_BOUND` in magnitude, or an internal state leaves its bound, and remembers
    which (``diverged``, ``stop``)."""

    def __init__(self, tracking: TrackingDiagram, internal: InternalStates | None = None):
        self._plant, self._diagram = tracking.plant, tracking.diagram
        self._x_port = PlantStatePort(tracking.plant)
        self._internal = internal
        self.diverged = False
        self.stop: InternalStateStop | None = None

    def __call__(self, root_context: Context) -> EventStatus:
        x = self._x_port.Eval(self._plant.GetMyContextFromRoot(root_context))
        if not np.all(np.isfinite(x)) or np.max(np.abs(x)) > STATE_BOUND:
            self.diverged = True
            return EventStatus.ReachedTermination(self._diagram, "plant state diverged")
        if self._internal is not None:
            self.stop = self._internal.violation(x, root_context.get_time())
            if self.stop is not None:
                return EventStatus.ReachedTermination(self._diagram, self.stop.message())
        return EventStatus.Succeeded()


def _RunTracking(
    tracking: TrackingDiagram,
    x0: np.ndarray,
    duration: float,
    min_step_size: float,
    internal: InternalStates | None = None,
) -> tuple[Context, bool, InternalStateStop | None]:
    """Simulate from ``x0`` for ``duration`` s; (the root context, whether it diverged,
    the internal state's stop if one left its bound)."""
    simulator = Simulator(tracking.diagram)
    ConfigureSimulator(simulator, min_step_size=min_step_size)
    context = simulator.get_mutable_context()
    plant = tracking.plant
    SetPlantParameters(plant, plant.GetMyMutableContextFromRoot(context), tracking.plant_parameters)
    SetPlantState(plant, plant.GetMyMutableContextFromRoot(context), x0)
    monitor = _DivergenceMonitor(tracking, internal)
    simulator.set_monitor(monitor)
    if AdvanceDiverges(simulator, duration, initialize=True):
        return context, True, monitor.stop
    return context, monitor.diverged, monitor.stop


def _ReadTrackingLogs(
    tracking: TrackingDiagram,
    context: Context,
    diverged: bool,
    rms_outputs: tuple[int, ...] | None,
    internal: InternalStates | None = None,
    stop: InternalStateStop | None = None,
) -> TrackingResult:
    """The logged samples of a run in ``context`` as a :class:`TrackingResult`."""
    x_log = tracking.loggers["x"].FindLog(context)
    xi_d_log = tracking.loggers["xi_d"].FindLog(context)
    num = min(x_log.num_samples(), xi_d_log.num_samples())
    y_slots = tracking.reference.y_slots
    times = x_log.sample_times()[:num]
    x = x_log.data()[:, :num].T
    y = tracking.xi_map.xi(x)[:, y_slots]
    y_desired = xi_d_log.data()[y_slots, :num].T
    u = None
    if "u" in tracking.loggers:
        # Logged inputs are one sample late (the value held over the previous interval).
        u = tracking.loggers["u"].FindLog(context).data().T[1 : num + 1]
    ranges = None if internal is None else internal.ranges(x, stop)
    return TrackingResult.from_samples(
        times, y, y_desired, rms_outputs, diverged, u, x, internal_ranges=ranges, stop=stop
    )


def SimulateTracking(
    tracking: TrackingDiagram,
    x0: np.ndarray,
    duration: float,
    *,
    min_step_size: float = MIN_STEP_SIZE,
    rms_outputs: tuple[int, ...] | None = None,
    internal: InternalStates | None = None,
) -> TrackingResult:
    """Simulate the tracking diagram from plant state ``x0`` for ``duration`` seconds.

    The run stops early, and is marked diverged with ``rms_error = inf``, when the plant
    state becomes non-finite or exceeds ``STATE_BOUND`` in magnitude, or when the
    simulator raises a RuntimeError. With ``internal``, the result reports the internal
    states' ranges, and the run stops early, with its ``stop`` naming the state, its
    value, the bound and the time (and ``rms_error = inf``), once one leaves its bound. The integrator is set up by
    :func:`~fbl_drake.diagrams.simulation.ConfigureSimulator`: its error control may not
    take steps below ``min_step_size`` (it raises instead).

    Args:
        tracking: a diagram from :func:`BuildTrackingDiagram` or
            :func:`BuildLinearTrackingDiagram`.
        x0: the initial plant state, size n, finite.
        duration: the simulated time (s, finite, > 0).
        min_step_size: the smallest integrator step (s) of a run that has not diverged;
            healthy runs at dt = 0.05 take steps of 1e-4 s and more.
        rms_outputs: the outputs whose error ``rms_error`` measures (default: all).
        internal: the plant's internal states (an underactuated plant's zero dynamics)
            to report and keep within their bounds (None: none).

    Returns:
        The outputs and desired outputs at the logged samples and their RMS error.

    Raises:
        ValueError: if ``x0`` has the wrong size or is not finite, ``duration`` or
            ``min_step_size`` is not a finite number > 0, or an internal state's index is
            not a state.
    """
    n = tracking.xi_map.num_states
    x0_array = np.asarray(x0, float)
    if x0_array.shape != (n,):
        raise ValueError(f"x0 must have {n} entries, got shape {x0_array.shape}: {x0!r}")
    if not np.all(np.isfinite(x0_array)):
        raise ValueError(f"x0 must be finite, got {x0!r}")
    duration = checks.positive("duration", duration)
    min_step_size = checks.positive("min_step_size", min_step_size)
    if internal is not None:
        internal.check_size(n)
    context, diverged, stop = _RunTracking(tracking, x0_array, duration, min_step_size, internal)
    return _ReadTrackingLogs(tracking, context, diverged, rms_outputs, internal, stop)
