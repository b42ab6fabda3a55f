"""Held-out one-step losses and tracking runs of the nominal, ideal and learned controllers."""

import math
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import LeafSystem

from fbl_drake.diagrams.internal_states import InternalStates
from fbl_drake.diagrams.tracking_diagram import (
    BuildLinearTrackingDiagram,
    BuildTrackingDiagram,
    SimulateTracking,
    TrackingDiagram,
    TrackingResult,
)
from fbl_drake.experiments.config import EvaluationConfig, TrackingConfig
from fbl_drake.learning.problem import LinearizationProblem
from fbl_drake.learning.rollout_requests import RolloutRequests
from fbl_drake.learning.rollout_worker import RolloutWorker


def heldout_requests(problem: LinearizationProblem, config: EvaluationConfig) -> RolloutRequests:
    """A fixed, seeded set of one-step (x, v) samples from X and V (the problem's ball of
    virtual inputs), without noise."""
    rng = np.random.default_rng(config.seed)
    return RolloutRequests.sample(
        rng,
        problem.state_box,
        config.num_samples,
        1,
        problem.num_inputs,
        0.0,
        problem.virtual_input_radius,
        num_outputs=problem.num_outputs,
    )


@dataclass
class LossEvaluation:
    """Mean one-step loss of each controller on the held-out set.

    ``normalised = learned / nominal``; ``gap_closed = (nominal - learned) / (nominal - ideal)``.
    """

    nominal: float
    ideal: float
    learned: float
    normalised: float
    gap_closed: float

    def figures(self) -> dict[str, float]:
        """The printed names: ``nominal_loss``, ``ideal_loss``, ``learned_loss``,
        ``normalised_loss``, ``gap_closed``."""
        return {
            "nominal_loss": self.nominal,
            "ideal_loss": self.ideal,
            "learned_loss": self.learned,
            "normalised_loss": self.normalised,
            "gap_closed": self.gap_closed,
        }


class Evaluator:
    """Scores controllers of one problem on one held-out set, through the training diagram.

    Args:
        problem: the learning problem.
        config: the held-out set's size and seed.
        learned_worker: a worker of the learned controller to reuse (built when None).
    """

    def __init__(
        self,
        problem: LinearizationProblem,
        config: EvaluationConfig,
        learned_worker: RolloutWorker | None = None,
    ):
        self.problem = problem
        self.requests = heldout_requests(problem, config)
        self._learned = learned_worker or problem.make_worker("learned")
        self._baselines: dict[str, float] = {}

    def mean_loss(self, controller: str, theta: np.ndarray | None = None) -> float:
        """Mean held-out loss of ``learned`` (with ``theta``), ``nominal`` or ``ideal``."""
        if controller == "learned":
            return float(np.mean(self._learned.collect(theta, self.requests).loss))
        if controller not in self._baselines:
            worker = self.problem.make_worker(controller)
            self._baselines[controller] = float(np.mean(worker.collect(None, self.requests).loss))
        return self._baselines[controller]

    def evaluate(self, theta: np.ndarray) -> LossEvaluation:
        nominal, ideal = self.mean_loss("nominal"), self.mean_loss("ideal")
        learned = self.mean_loss("learned", theta)
        gap = nominal - ideal
        return LossEvaluation(
            nominal=nominal,
            ideal=ideal,
            learned=learned,
            normalised=learned / nominal if nominal > 0 else math.nan,
            gap_closed=(nominal - learned) / gap if gap > 0 else math.nan,
        )


def make_reference_source(problem: LinearizationProblem, config: TrackingConfig) -> LeafSystem:
    """The reference of ``config`` on every output, around the plant family's
    ``reference_centre`` (zero if it has none) plus the reference's own offset."""
    factory = problem.factory
    gamma = factory.relative_degree
    centre = np.zeros(len(gamma)) if factory.reference_centre is None else factory.reference_centre
    return config.reference.make_source(gamma, np.asarray(centre, float))


def build_tracking(
    problem: LinearizationProblem, controller: str, theta: np.ndarray | None, config: TrackingConfig
) -> TrackingDiagram:
    """The tracking diagram of ``controller`` (learned: nominal model plus correction)."""
    return BuildTrackingDiagram(
        **problem.loop_arguments(controller),
        reference_source=make_reference_source(problem, config),
        theta=theta if controller == "learned" else None,
        state_cost=config.state_cost,
        input_cost=config.input_cost,
    )


def initial_state(
    problem: LinearizationProblem, tracking: TrackingDiagram, initial_error: float
) -> np.ndarray:
    """The state whose xi equals the reference's xi_d(0), with ``initial_error`` added to
    every output."""
    return start_state(problem, tracking.reference_source, initial_error)


def start_state(
    problem: LinearizationProblem, source: LeafSystem, initial_error: float
) -> np.ndarray:
    """:func:`initial_state` of the reference ``source`` itself (no diagram needed): where
    ``track`` starts, and where ``control`` settles the robot. An underactuated family's
    internal states (which xi leaves free) start at rest, at their part of the centre of X."""
    xi0 = initial_xi(problem, source, initial_error)
    box = problem.state_box
    guess = 0.5 * (np.asarray(box.low) + np.asarray(box.high))  # centre of X
    return problem.xi_map.state_with_xi(xi0, guess, fixed=problem.factory.internal_states)


def initial_xi(
    problem: LinearizationProblem, source: LeafSystem, initial_error: float
) -> np.ndarray:
    """The reference's xi_d(0) with ``initial_error`` added to every output: where every
    tracking run starts."""
    xi0 = np.array(source.GetOutputPort("xi_d").Eval(source.CreateDefaultContext()), float)
    xi0[problem.reference.y_slots] += initial_error
    return xi0


def track(
    problem: LinearizationProblem, controller: str, theta: np.ndarray | None, config: TrackingConfig
) -> TrackingResult:
    """Track the reference for ``config.duration`` seconds, starting on it (plus
    ``config.initial_error`` on every output). For an underactuated family the result
    reports its internal states' ranges, and the run stops (``TrackingResult.stop``) once
    one leaves its bound (``PlantFactory.internal_bounds``)."""
    tracking = build_tracking(problem, controller, theta, config)
    x0 = initial_state(problem, tracking, config.initial_error)
    return SimulateTracking(
        tracking,
        x0,
        config.duration,
        rms_outputs=problem.factory.tracking_outputs,
        internal=InternalStates.of(problem.factory),
    )


def track_linear_reference(problem: LinearizationProblem, config: TrackingConfig) -> TrackingResult:
    """The desired linear system's own tracking run: the sampled chain of integrators
    xi_{k+1} = Abar xi_k + Bbar v_k under the same LQR law, reference and start as
    :func:`track`, i.e. what a perfectly linearized plant does (the paper's Fig. 2b
    "desired linear system"). Its error is the floor that the reference model and the LQR
    weights put under every controller's: no linearizing law can track better than the
    system it makes the plant into."""
    source = make_reference_source(problem, config)
    tracking = BuildLinearTrackingDiagram(
        problem.reference, source, config.state_cost, config.input_cost
    )
    xi0 = initial_xi(problem, source, config.initial_error)
    return SimulateTracking(
        tracking, xi0, config.duration, rms_outputs=problem.factory.tracking_outputs
    )


#: The controllers :func:`track_all` runs, in order; ``linear`` is the desired linear system.
TRACKED = ("ideal", "nominal", "learned", "linear")


def track_all(
    problem: LinearizationProblem,
    theta: np.ndarray | None,
    config: TrackingConfig,
    controllers: tuple[str, ...] = TRACKED,
) -> dict[str, TrackingResult]:
    """Tracking runs of ``controllers`` (``ideal``, ``nominal``, ``learned`` with ``theta``,
    and ``linear``: :func:`track_linear_reference`), by name."""
    return {
        c: track_linear_reference(problem, config)
        if c == "linear"
        else track(problem, c, theta if c == "learned" else None, config)
        for c in controllers
    }


def tracking_figures(
    results: dict[str, TrackingResult],
    outputs: tuple[int, ...] | None = None,
    effort_limits: np.ndarray | None = None,
) -> dict[str, float]:
    """Per controller: ``tracking_rms_<name>``, ``tracking_l2_<name>`` (the total l2 error
    over ``outputs``, see :meth:`TrackingResult.total_l2_error`), for a plant with
    effort limits, ``effort_limit_share_<name>`` (the share of control steps at a limit)
    and, for a plant with internal states (the runs that report them),
    ``tracking_stopped_<name>`` (1 if an internal state left its bound, else 0) and
    ``internal_min_<state>_<name>``, ``internal_max_<state>_<name>`` (their range)."""
    figures: dict[str, float] = {}
    for name, result in results.items():
        figures[f"tracking_rms_{name}"] = result.rms_error
    for name, result in results.items():
        figures[f"tracking_l2_{name}"] = result.total_l2_error(outputs)
    if effort_limits is not None:
        for name, result in results.items():
            if result.u is None:  # the desired linear system has no plant input
                continue
            figures[f"effort_limit_share_{name}"] = result.share_at_limits(effort_limits)
    figures.update(internal_state_figures(results))
    return figures


def internal_state_figures(results: dict[str, TrackingResult]) -> dict[str, float]:
    """``tracking_stopped_<name>`` and each internal state's ``internal_min_<state>_<name>``,
    ``internal_max_<state>_<name>`` of the runs that report internal states."""
    figures: dict[str, float] = {}
    for name, result in results.items():
        if result.internal_ranges is None:
            continue
        figures[f"tracking_stopped_{name}"] = float(result.stopped)
        for state, (low, high) in result.internal_ranges.items():
            figures[f"internal_min_{state}_{name}"] = low
            figures[f"internal_max_{state}_{name}"] = high
    return figures


def tracking_stops(results: dict[str, TrackingResult]) -> list[str]:
    """One line per run that an internal state stopped: ``<name> stopped: <message>``."""
    return [f"{name} stopped: {r.stop.message()}" for name, r in results.items() if r.stopped]
