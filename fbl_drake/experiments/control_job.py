"""``fbl_drake control``: a run's linearizing law with LQR tracking, against a robot over LCM."""

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fbl_drake.analysis.running_gram import DEFAULT_RIDGE, LeverageSketch, RunningGram
from fbl_drake.analysis.visited_transitions import VisitedTransitions
from fbl_drake.bases.linear_correction import LinearCorrection
from fbl_drake.diagrams.learned_law import LearnedLaw
from fbl_drake.diagrams.tracking_diagram import TrackingResult
from fbl_drake.experiments.config import ExperimentConfig
from fbl_drake.experiments.evaluation import make_reference_source, start_state, tracking_figures
from fbl_drake.experiments.figures import plot_intervention
from fbl_drake.experiments.json_files import dumps_strict
from fbl_drake.experiments.train_job import VISITED_FILE, write_tracking_figures
from fbl_drake.learning.problem import LinearizationProblem
from fbl_drake.learning.recursive_least_squares import TrustedCorrection
from fbl_drake.robot.robot_link import TIME_TOLERANCE, RobotLink
from fbl_drake.robot.safe_commands import RobotSafetyStop, SafeCommands, joint_names
from fbl_drake.systems.lqr_tracking_law import LqrTrackingLaw


class NotSettled(RuntimeError):
    """Settling did not reach the start state: the run is not scored."""


class ControlStopped(RuntimeError):
    """A control run that ended without a score (a safety stop, a clock jump, settling
    that did not reach the start state).

    Attributes:
        controller: the law's name.
        trace: every step sent (settling included): ``time`` (robot, s), ``x``, ``u_law``,
            ``u`` (sent), ``intervened``.
        statistics: the link's and the safety layer's counts.
    """

    def __init__(self, reason: str, controller: str, trace: dict, statistics: dict):
        super().__init__(reason)
        self.controller, self.trace, self.statistics = controller, trace, statistics


#: Rows of the sketch that estimates a command's leverage (relative error sqrt(2 / k)).
TRUST_SKETCH_SIZE = 128
#: Where ``control`` writes inside a run folder (unless ``--output``).
CONTROL_DIR = "robot"


@dataclass
class ControlRecord:
    """One control run on the robot, sampled at every dt boundary of its scored phase.

    Attributes:
        controller: ``learned``, ``nominal`` or ``ideal``.
        times: the reference's time at each sample (s, from 0), shape (N,).
        robot_times: the robot's clock at each sample's status (s, from the scored
            phase's start), shape (N,).
        x, xi_d, u: the robot's state, the desired xi and the input sent at each sample
            (clipped to the effort limits), shapes (N, n), (N, |gamma|), (N, q).
        u_law: the law's input before the safety layer, shape (N, q).
        intervened: whether the safety filter replaced the law's command, shape (N,).
        tracking: the samples as a :class:`TrackingResult` (scored as in-process tracking).
        trace: every step sent, settling included (``time``, ``x``, ``u_law``, ``u``,
            ``intervened``).
        statistics: :meth:`RobotLink.statistics` and the safety layer's counts over the
            whole run (settling included), and ``settle_error_rad`` (the largest joint
            error from the start state when settling ended).
    """

    controller: str
    times: np.ndarray
    robot_times: np.ndarray
    x: np.ndarray
    xi_d: np.ndarray
    u: np.ndarray
    u_law: np.ndarray
    intervened: np.ndarray
    tracking: TrackingResult
    statistics: dict[str, float]
    trace: dict[str, np.ndarray]


class _Loop:
    """The control law on the robot: at a status, v = feedforward - K (xi - xi_d), u =
    the law's u(x, v) through the safety layer (:class:`SafeCommands`: the correction
    bounded, the safety filter, the effort limits), sent at once."""

    def __init__(
        self,
        problem: LinearizationProblem,
        law: LearnedLaw,
        K: np.ndarray,
        link: RobotLink,
        safety: SafeCommands,
        trust: TrustedCorrection | None = None,
    ):
        self.problem, self.law, self.K, self.link, self.safety = problem, law, K, link, safety
        self.trust = trust
        self.context = law.CreateDefaultContext()
        self._first = None
        #: Every step sent, settling included (what a stopped run leaves).
        self.trace = {name: [] for name in ("time", "x", "u_law", "u", "intervened", "trust")}

    def arrays(self) -> dict[str, np.ndarray]:
        """:attr:`trace` as arrays."""
        trace = {name: np.array(values, float) for name, values in self.trace.items()}
        trace["intervened"] = trace["intervened"].astype(bool)
        return trace

    def statistics(self) -> dict[str, float]:
        """The trust weights' mean and minimum over the steps sent (1 without trust), and
        with the trust the commands its ``robot.authority_floor`` repaired
        (``authority_floored``)."""
        weights = np.asarray(self.trace["trust"], float)
        if not weights.size:
            return {}
        floored = {} if self.trust is None else {"authority_floored": self.trust.floored}
        return {
            "trust_weight_mean": float(weights.mean()),
            "trust_weight_min": float(weights.min()),
            **floored,
        }

    def warm_up(self, x: np.ndarray) -> None:
        """Evaluate the law, the trust and the filter once at ``x``: their first calls
        build what later calls reuse (measured: 0.4 s), which must not delay the first
        command."""
        v = np.zeros(self.problem.num_outputs)
        u = self.law.CalcInput(self.context, x, v)
        if self.trust is not None:
            self.trust.weights(x[None], v[None])
        self.safety.filter.Filter(x, u)
        self.safety.filter.Filter(x, u + 1e3)  # a replacement: the QP's first solve

    def first_status(self):
        """The robot's first status from now on (answered by the next :meth:`step`):
        statuses that queued up before (while the law warmed up) are passed over."""
        self.link.drain()
        self._first = self.link.wait_until(-math.inf)
        return self._first[0]

    def step(self, robot_time: float, xi_d: np.ndarray, feedforward: np.ndarray):
        """Answer the first status at or after ``robot_time``; (its status, the input
        sent, the law's input, whether the filter replaced it).

        Raises:
            RobotSafetyStop: the filter found no safe command (its braking was sent), or
                the robot's clock jumped (a driver that restarted: the run's times no
                longer mean anything).
        """
        resyncs = self.link.resyncs
        if self._first is not None and self._first[0].time >= robot_time - TIME_TOLERANCE:
            status, arrived = self._first
        else:
            status, arrived = self.link.wait_until(robot_time)
        if self.link.resyncs != resyncs:
            raise RobotSafetyStop(
                f"the robot's clock jumped to {status.time:.3f} s (a driver that restarted?); "
                "the run stopped, nothing was sent after it"
            )
        self._first = None
        v = feedforward - self.K @ (self.problem.xi(status.x) - xi_d)
        u_law = self.law.CalcInput(self.context, status.x, v)
        weight, correction, decoupling = 1.0, None, None
        if self.law.correction is not None:
            correction = self.law.CalcCorrection(self.context)
            if self.trust is not None:  # the correction blended away from the run's data
                # The nominal model at x, once: the trust's floor and the filter's.
                decoupling = self.safety.filter.CalcDecoupling(status.x)
                u_law, correction, weight = self.trust.blend(
                    status.x, v, u_law, correction, decoupling[1]
                )
            u_law, correction = self.safety.bounded(u_law, correction)
            if self.trust is None:  # an untrusted correction is not the filter's model
                correction = None
        filtered = self.safety.filtered_commands
        _, sent, stop = self.safety.command(status.time, status.x, u_law, correction, decoupling)
        self.link.send(status, arrived, sent)
        intervened = self.safety.filtered_commands > filtered
        values = (status.time, status.x, u_law, sent, intervened, weight)
        for name, value in zip(self.trace, values, strict=True):
            self.trace[name].append(value)
        if stop is not None:
            raise RobotSafetyStop(stop)
        return status, sent, u_law, intervened


def run_control(
    config: ExperimentConfig,
    problem: LinearizationProblem,
    law: LearnedLaw,
    link: RobotLink,
    controller: str,
    duration: float,
    settle: float,
    log: Callable[[str], None] = print,
    trust: TrustedCorrection | None = None,
) -> ControlRecord:
    """Settle the robot at the in-process tracking run's start state, then track the
    reference of ``config.tracking`` from its t = 0 for ``duration`` s (robot time), both
    with ``law`` and the LQR gain of the tracking settings, one command per dt.

    Every command goes through ``safety`` (the learned correction bounded to
    ``robot.max_correction``, the safety filter, the effort limits); with ``trust`` the
    learned correction is first blended toward zero by its weights at (x, v). Settling must end
    within ``robot.settle_tolerance`` of the start state (the largest joint error), or
    the run is not scored.

    Raises:
        RobotLost: if the robot stops sending statuses (``robot.status_timeout_s``).
        ControlStopped: with every step sent and the counts, if the safety filter found
            no safe command or the robot's clock jumped (from a ``RobotSafetyStop``), or
            settling ended further than ``robot.settle_tolerance`` from the start state
            (from a ``NotSettled``, saying how far).
    """
    tracking = config.tracking
    source = make_reference_source(problem, tracking)
    K = LqrTrackingLaw(problem.reference, tracking.state_cost, tracking.input_cost).K
    safety = SafeCommands(problem, config.robot)
    loop = _Loop(problem, law, K, link, safety, trust)
    try:
        settle_error, times, arrays, result = _settle_and_track(
            config, problem, loop, source, duration, settle, log
        )
    except (RobotSafetyStop, NotSettled) as error:
        statistics = {**link.statistics(), **safety.statistics(), **loop.statistics()}
        raise ControlStopped(str(error), controller, loop.arrays(), statistics) from error
    statistics = {**link.statistics(), **safety.statistics(), **loop.statistics(),
                  "settle_error_rad": settle_error}  # fmt: skip
    return ControlRecord(
        controller, times, tracking=result, statistics=statistics, trace=loop.arrays(), **arrays
    )


def _settle_and_track(config, problem, loop: _Loop, source, duration: float, settle: float, log):
    """The two phases of :func:`run_control`: (the settle error, the sample times, the
    samples, the tracking result)."""
    tracking, dt = config.tracking, config.dt
    source_context = source.CreateDefaultContext()
    set_point = np.zeros(problem.reference.num_xi)  # the start state's outputs, at rest
    y_slots = problem.reference.y_slots
    x_start = start_state(problem, source, tracking.initial_error)
    set_point[y_slots] = problem.xi(x_start)[y_slots]
    loop.warm_up(x_start)
    status = loop.first_status()
    start = status.time
    log(f"robot found at t = {start:.3f} s; settling for {settle:g} s")
    zeros = np.zeros(problem.num_outputs)  # the feedforward, one per output
    settle_steps = int(round(settle / dt))
    for k in range(settle_steps):
        status = loop.step(start + k * dt, set_point, zeros)[0]
    settle_error = float(np.max(np.abs(problem.xi(status.x)[y_slots] - set_point[y_slots])))
    tolerance = config.robot.settle_tolerance
    if settle_error > tolerance:
        raise NotSettled(
            f"settling ended {settle_error:.3g} rad from the start state (the largest joint "
            f"error; robot.settle_tolerance {tolerance:g} rad) after {settle:g} s: the run "
            "is not scored; settle longer (--settle) or start the robot nearer"
        )
    log(f"settled within {settle_error:.3g} rad of the start state")
    start += settle_steps * dt
    samples = int(round(duration / dt)) + 1  # both ends, as in-process tracking logs
    rows = {name: [] for name in ("robot_times", "x", "xi_d", "u", "u_law", "intervened")}
    for k in range(samples):
        source_context.SetTime(k * dt)
        xi_d = source.GetOutputPort("xi_d").Eval(source_context).copy()
        feedforward = source.GetOutputPort("feedforward").Eval(source_context)
        status, u, u_law, intervened = loop.step(start + k * dt, xi_d, feedforward)
        values = (status.time - start, status.x, xi_d, u, u_law, intervened)
        for name, value in zip(rows, values, strict=True):
            rows[name].append(value)
    arrays = {name: np.array(values, float) for name, values in rows.items()}
    arrays["intervened"] = arrays["intervened"].astype(bool)
    times = dt * np.arange(samples)
    result = TrackingResult.from_samples(
        times,
        problem.xi(arrays["x"])[:, y_slots],
        arrays["xi_d"][:, y_slots],
        problem.factory.tracking_outputs,
        u=arrays["u"][:-1],  # as in-process tracking logs it: the input held after each
        # sample but the last
        x=arrays["x"],
    )
    return settle_error, times, arrays, result


def write_control(
    config: ExperimentConfig,
    problem: LinearizationProblem,
    record: ControlRecord,
    folder: Path,
    settings: dict,
) -> dict[str, float]:
    """``control_<controller>.npz`` (time, robot_time, x, xi_d, u, u_law, intervened),
    ``control_<controller>.json``
    (the tracking figures of in-process tracking, the link's statistics, ``settings``) and
    the tracking figures, in ``folder``; returns the figures written."""
    folder.mkdir(parents=True, exist_ok=True)
    c, factory = record.controller, problem.factory
    np.savez(
        folder / f"control_{c}.npz",
        time=record.times,
        robot_time=record.robot_times,
        x=record.x,
        xi_d=record.xi_d,
        u=record.u,
        u_law=record.u_law,
        intervened=record.intervened,
    )
    figures = tracking_figures(
        {c: record.tracking}, factory.tracking_outputs, factory.effort_limits
    )
    figures.update(record.statistics)
    text = dumps_strict({**figures, "settings": settings}, indent=2)
    (folder / f"control_{c}.json").write_text(text, encoding="utf-8")
    stem = folder / f"tracking_{config.tracking.reference.name}_{c}"
    write_tracking_figures(problem, config, {c: record.tracking}, stem)
    write_intervention_figure(problem, config, record.trace, folder / f"safety_filter_{c}.png")
    return figures


def write_stopped(
    config: ExperimentConfig,
    problem: LinearizationProblem,
    stopped: ControlStopped,
    folder: Path,
    settings: dict,
) -> None:
    """What a run that ended without a score leaves in ``folder``:
    ``control_<controller>_stopped.json`` (the reason, the link's and the filter's counts,
    ``settings``), ``control_<controller>_stopped.npz`` (every step sent) and the filter's
    figure if it acted."""
    folder.mkdir(parents=True, exist_ok=True)
    stem = folder / f"control_{stopped.controller}_stopped"
    np.savez(stem.with_suffix(".npz"), **stopped.trace)
    text = dumps_strict(
        {"stopped": str(stopped), **stopped.statistics, "settings": settings}, indent=2
    )
    stem.with_suffix(".json").write_text(text, encoding="utf-8")
    path = folder / f"safety_filter_{stopped.controller}.png"
    write_intervention_figure(problem, config, stopped.trace, path)


def write_intervention_figure(
    problem: LinearizationProblem, config: ExperimentConfig, trace: dict, path: Path
) -> Path | None:
    """The joint whose commands the filter moved most: its position against its limits,
    the law's command and the one sent, over every step of ``trace``
    (:func:`plot_intervention`); None if the filter never acted."""
    if not trace["intervened"].any():
        return None
    moved = np.abs(trace["u_law"] - trace["u"])[trace["intervened"]]
    joint = int(np.argmax(moved.sum(axis=0)))
    low, high = (float(np.asarray(limit)[joint]) for limit in problem.factory.position_limits)
    return plot_intervention(
        trace["time"] - trace["time"][0],
        trace["x"][:, joint],
        trace["u_law"][:, joint],
        trace["u"][:, joint],
        trace["intervened"],
        (low, high),
        config.robot.safety_margin,
        path,
        joint_names(problem)[joint],
    )


def run_trust(
    run_dir: Path,
    problem: LinearizationProblem,
    theta,
    authority_floor: float = -math.inf,
    ridge: float = math.nan,
) -> TrustedCorrection | None:
    """The trust in a run's correction from what it visited (``visited.npz``: the Gram
    matrix of its (x, v)), keeping ``authority_floor`` of the nominal law's gain
    (``robot.authority_floor``); None for a correction that is not linear in theta, or a
    run folder without ``visited.npz`` (``fit``'s).

    The leverage is at the fit's relative ``ridge`` (the least-squares learner's chosen
    weight, as its checkpoint keeps it), the regularisation theta was solved with; NaN
    (another learner, no fit yet) takes the Gram matrix's own small ridge, the most
    cautious trust."""
    path = Path(run_dir) / VISITED_FILE
    parameterization = problem.parameterization
    if not isinstance(parameterization, LinearCorrection) or not path.exists():
        return None
    visited = VisitedTransitions.load(path)
    if not len(visited):
        return None
    fitted = math.isfinite(ridge) and ridge > DEFAULT_RIDGE
    gram = RunningGram(parameterization, ridge=ridge if fitted else DEFAULT_RIDGE)
    gram.add(visited.x, visited.v)
    # The leverage from a sketch: about 40 us a command instead of 0.75 ms for the arm.
    coverage = LeverageSketch(gram, TRUST_SKETCH_SIZE, np.random.default_rng(0))
    box = (np.asarray(problem.state_box.low), np.asarray(problem.state_box.high))
    return TrustedCorrection(
        lambda x, v: parameterization.correction(theta, x, v), coverage, box=box,
        v_radius=problem.virtual_input_radius, authority_floor=authority_floor,
    )  # fmt: skip
