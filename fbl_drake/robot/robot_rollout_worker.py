"""Rollouts on a robot over LCM: transitions along the robot's own motion."""

from __future__ import annotations

import contextlib
import gc
import json
import os
import sys
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import Future
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from fbl_drake.diagrams.learned_law import LearnedLaw
from fbl_drake.learning.problem import LinearizationProblem
from fbl_drake.learning.recursive_least_squares import TrustedCorrection
from fbl_drake.learning.rollout_batch import RolloutBatch, score_diverged_steps
from fbl_drake.learning.rollout_requests import RolloutRequests, step_within_ball
from fbl_drake.learning.rollout_worker import RolloutWorker
from fbl_drake.learning.trusted_linear_correction import TrustedLinearCorrection
from fbl_drake.robot.background_fit import BackgroundFit, FitResult
from fbl_drake.robot.bouncing_motion import BouncingMotion
from fbl_drake.robot.designed_motion import DesignedMotion
from fbl_drake.robot.exploratory_motion import ExploratoryMotion
from fbl_drake.robot.iiwa_adapter import IiwaTorqueAdapter
from fbl_drake.robot.robot_adapter import RobotAdapter, RobotStatus
from fbl_drake.robot.robot_config import RobotConfig
from fbl_drake.robot.robot_link import RobotLink, _stderr, next_log_path
from fbl_drake.robot.safe_commands import MakeSafetyFilter, RobotSafetyStop, SafeCommands
from fbl_drake.robot.status_guard import RobotLimits
from fbl_drake.robot.transition_log import TransitionLog, batch_key, read_transitions

__all__ = ["RobotRolloutWorker", "RobotSafetyStop", "real_time_collection"]

#: Each proposal of learning while the arm moves, one JSON line, in the run folder.
ONLINE_FILE = "online.jsonl"
#: The interpreter's switch interval during collection (s).
SWITCH_INTERVAL = 2e-4
#: Two statuses this far from dt apart still make one step (s): utime is in microseconds.
STEP_TOLERANCE = 2e-6
#: The real-time priority of a robot's loop thread while it collects (``real_time_thread``).
LOOP_PRIORITY = 10


@contextlib.contextmanager
def real_time_thread() -> Iterator[None]:
    """This thread under Linux's first-in first-out real-time policy at
    ``LOOP_PRIORITY`` in the block, where the process may set it (else unchanged): a
    status then wakes the loop at once, and so does Python's interpreter lock handed back
    to it, where a time-shared thread waited for a core behind the robot's process and the
    fit's thread. Threads it starts inherit the policy: the fit's and the design's set
    themselves back (``background_fit._lower_priority``)."""
    thread = threading.get_native_id()
    try:
        policy, param = os.sched_getscheduler(thread), os.sched_getparam(thread)
        os.sched_setscheduler(thread, os.SCHED_FIFO, os.sched_param(LOOP_PRIORITY))
    except (AttributeError, OSError):  # not Linux, or not allowed
        yield
        return
    try:
        yield
    finally:
        os.sched_setscheduler(thread, policy, param)


@contextlib.contextmanager
def real_time_collection() -> Iterator[None]:
    """This process set for real-time loops, and set back after: Python's cyclic garbage
    collector paused (and run once after), the interpreter's switch interval
    ``SWITCH_INTERVAL``, BLAS on one thread.

    Python's cyclic collector, run in the middle of a step, would delay that step's
    command. The switch interval is 5 ms by default; at ``SWITCH_INTERVAL`` the fit's and
    the design's threads (and the other robots' loops) hand the interpreter back to a loop
    that soon when its status arrives. OpenBLAS's threads spin between calls, and on a
    small machine they took the cores from the loop and the robot's process (measured on
    2 cores with the designed motion: 90 commands of 2,000 missed and a 99th-percentile
    latency of 3.9 ms).
    """
    enabled, interval = gc.isenabled(), sys.getswitchinterval()
    gc.disable()
    sys.setswitchinterval(SWITCH_INTERVAL)
    try:
        with threadpool_limits(limits=1, user_api="blas"):
            yield
    finally:
        sys.setswitchinterval(interval)
        if enabled:
            gc.enable()
            gc.collect()


class RobotRolloutWorker(RolloutWorker):
    """A rollout source whose plant is a robot on an LCM bus: this process holds no
    simulator of it.

    A real arm cannot be reset to a sampled x_0, so the requests' ``x0`` are not used:
    collection runs the current law (nominal + correction with the batch's theta, plus the
    requests' noise w_k) continuously while the arm follows an :class:`ExploratoryMotion`
    through X, with v_k = the motion's virtual input + the requests' v_k (drawn from V). At
    every status whose time is a multiple of dt after the first, one step ends and the next
    begins: rollout r's steps are consecutive steps of the motion, and the batch records
    where each started (``x[:, 0]``) and the v_k it applied. A step whose end status is not
    dt after its start (a lost status) is kept out (``valid`` False), as a diverged step
    would be; the learners take the batch unchanged.

    Every transition is appended to ``transitions_dir`` (:class:`TransitionLog`) as it
    ends, keyed by the batch (theta and the requests): a learner killed mid-batch and
    resumed from its checkpoint asks for the same batch again and this worker continues it
    after the rows already logged. With ``robot.log_lcm`` every message goes to
    ``lcm.log`` beside it.

    Safety: every command goes through :class:`SafeCommands`: the correction is clipped
    to ``robot.max_correction`` times the family's input scale (a change of joint
    acceleration of that many rad/s² at most: a wild fit cannot fling the light wrist;
    counted, ``correction_clipped``); then the :class:`SafetyFilter` replaces a command
    that would take a joint past its limit minus ``robot.safety_margin`` (braking
    included) or past its velocity limit by the nearest safe one (counted,
    ``filtered_commands``; the step logs the command sent, so least squares learns from
    what the arm received, while a policy gradient sees a behaviour that was not its
    own); when the filter finds none, it brakes and collection stops
    (:class:`RobotSafetyStop`, naming the joint and where it is against its limit; the
    robot's driver then holds the arm on its watchdog). Commands are clipped to the
    family's effort limits when sent (the logged u_k is unclipped, as in simulation, where
    the plant clips). Before each batch, the nominal law brings the arm back into X's
    joint range if it is outside (after a safety stop, or a run that ended outside; said
    on the log with the robot time it took; not recorded). A state outside X's joint range
    (counted, ``outside_x``) by more than ``robot.recentre_margin`` sends the motion back
    to X's centre; one further out than
    ``robot.fallback_margin`` (a learned law that does not hold the arm: a fit
    extrapolating from too few transitions) has its own input's correction taken away
    (counted, ``fallback_steps``: the commands with any input's correction taken away):
    with the trust, at each step that joint still moves away from X and its correction
    pushes it that way (one that pulls it back stays); without, until the next proposal
    taken (or the batch's end). Per joint, not the whole arm's: measured on
    the stand-in, the nominal law taking over the whole arm for a wrist beyond X dropped
    the shoulder's learned 34 N m of gravity correction in one command and flung the
    shoulder to 1.9 rad/s.

    Several robots can feed one learner (:class:`RobotFleetWorker`): each is one of these
    workers on a bus of its own, given the fleet's shared ``fit`` and ``transition_log``;
    each then runs its shard of a batch (:meth:`collect_shard`), follows the law the
    shared fit takes, and stops at the next rollout once :attr:`halt` is set.

    Args:
        problem: the learning problem (its nominal model, correction, reference model, X).
        config: the bus and the motion (``robot.*``; ``robot.lcm_url`` is this robot's).
        transitions_dir: where transitions are appended (None: not logged).
        adapter: the robot's protocol (default: Drake's iiwa protocol, torque only).
        seed: the seed of the motion's targets.
        log: where the worker's messages go (stderr).
        ridge_grid: the least-squares learner's relative ridge weights: with it (and
            ``robot.update_every`` > 0, a correction linear in theta) the law changes while
            the arm moves (:class:`BackgroundFit`); None: only between batches.
        fit: a fit shared with other robots (its owner starts and finishes each batch's
            learning, :meth:`start_online`); None: this worker's own, from ``ridge_grid``.
        transition_log: a log shared with other robots (None: this worker's own, in
            ``transitions_dir``).
        index: this robot's number among several (0 alone): its motion's seed, and the
            name of its LCM log (``lcm.log`` for robot 0, ``lcm-robot1.log`` ...).
    """

    def __init__(
        self,
        problem: LinearizationProblem,
        config: RobotConfig,
        transitions_dir: str | os.PathLike | None = None,
        adapter: RobotAdapter | None = None,
        seed: int = 0,
        log: Callable[[str], None] = _stderr,
        ridge_grid: np.ndarray | None = None,
        fit: BackgroundFit | None = None,
        transition_log: TransitionLog | None = None,
        index: int = 0,
    ):
        self.problem, self.config = problem, config.validate()
        self.index = index
        self.adapter = adapter or IiwaTorqueAdapter(problem.num_inputs)
        self._transitions_dir = None if transitions_dir is None else Path(transitions_dir)
        self._log, self._seed = log, seed
        self.law = LearnedLaw(problem.make_controller("nominal"), problem.parameterization)
        self._law_context = self.law.CreateDefaultContext()
        self._nominal = LearnedLaw(problem.make_controller("nominal"))
        self._nominal_context = self._nominal.CreateDefaultContext()
        m = problem.num_inputs
        #: The inputs whose correction is taken away (their joint ran away beyond X).
        self._fallback = np.zeros(m, bool)
        box = problem.state_box
        y_low = np.asarray(problem.factory.output_map(np.asarray(box.low)), float)
        y_high = np.asarray(problem.factory.output_map(np.asarray(box.high)), float)
        self._box = (np.asarray(box.low), np.asarray(box.high))
        self._q_box = (self._box[0][:m].copy(), self._box[1][:m].copy())  # X's joint range
        self._shared = fit is not None
        self.fit = fit if self._shared else BackgroundFit.of(problem, config, ridge_grid, seed)
        self.motion = self._make_motion(y_low, y_high, seed)
        self.safety = SafeCommands(problem, self.config)
        self._link: RobotLink | None = None
        self._transitions: TransitionLog | None = transition_log
        self._shared_log = transition_log is not None
        self.outside_x = self.fallback_steps = 0
        self.resumed_transitions = 0
        self.return_time_s = 0.0
        self._resyncs = 0
        self._trust: TrustedCorrection | None = None
        self._floored_before = 0  # commands floored by the trusts before the one in use
        #: Called with the newest coverage's figures (and ``updates_taken``) after each
        #: proposal, in the loop's thread: a progress bar's postfix.
        self.on_update: Callable[[dict[str, float]], None] | None = None
        #: Set (to why) by another thread: this robot's shard ends at its next rollout.
        self.halt: str | None = None
        self._fit_version = self._taken_version = 0

    @property
    def coverage_certified(self) -> str | None:
        """Why collection stopped on ``robot.coverage_target`` (None: it has not)."""
        return None if self.fit is None else self.fit.certified

    @property
    def updates(self) -> int:
        """Proposals judged while the arm moved (over every robot sharing the fit)."""
        return 0 if self.fit is None else self.fit.updates

    @property
    def updates_taken(self) -> int:
        """Proposals taken while the arm moved (over every robot sharing the fit)."""
        return 0 if self.fit is None else self.fit.updates_taken

    def _make_motion(self, y_low: np.ndarray, y_high: np.ndarray, seed: int):
        config, problem = self.config, self.problem
        options = dict(
            rate_limit=float(np.max(self._box[1][len(y_low) :])),
            rng=np.random.default_rng([seed, 19] + ([self.index] if self.index else [])),
            target_period=config.target_period,
            gain=config.motion_gain,
            integral=config.motion_integral,
            inset=config.motion_inset,
        )
        if config.motion == "designed" and self.fit is None:
            self._log(
                "robot.motion=designed designs from the Gram matrix of a least-squares fit "
                "while the arm moves; this learner has none: minimum-jerk segments to random "
                "targets (robot.motion=min-jerk) instead"
            )
        elif config.motion == "designed":
            self._design_filter = MakeSafetyFilter(problem, config)
            return DesignedMotion(
                problem.reference, y_low, y_high, chooser=self._choose,
                candidates=config.design_candidates, v_radius=problem.virtual_input_radius,
                **options,
            )  # fmt: skip
        motion = BouncingMotion if config.motion == "bounce" else ExploratoryMotion
        return motion(problem.reference, y_low, y_high, **options)

    def _choose(self, draw) -> Future:
        """:class:`DesignedMotion`'s chooser: in the design thread, the candidates ``draw``
        gives and the one of the largest D-optimal gain (the log-determinant's rise, from
        the coverage's sketch) whose predicted path the safety filter passes; None
        without a coverage yet."""
        coverage = self.fit.coverage
        if coverage is None:
            done = Future()
            done.set_result(([], None))
            return done
        fit = self.fit
        return fit.design(lambda: self._best_candidate(coverage, *draw(fit.pause)))

    def _best_candidate(self, coverage, candidates, paths) -> tuple[list, int | None]:
        design, scores = self.problem.parameterization.design, []
        for x, v in paths:
            self.fit.pause()
            scores.append(coverage.sketched_d_gain(design(x, v)))
        for index in np.argsort(scores)[::-1]:
            x, v = paths[index]
            if not any(
                self._design_verdict(xk, vk).intervened for xk, vk in zip(x, v, strict=True)
            ):
                return candidates, int(index)
        return candidates, None

    def _design_verdict(self, x: np.ndarray, v: np.ndarray):
        """The safety filter's verdict on the nominal law's command at (x, v), the model
        evaluated once for both (after the fit's :meth:`~BackgroundFit.pause`)."""
        self.fit.pause()
        beta, alpha = decoupling = self._design_filter.CalcDecoupling(x)
        return self._design_filter.Filter(x, beta + alpha @ v, decoupling=decoupling)

    # Connection ------------------------------------------------------------------------
    @property
    def link(self) -> RobotLink:
        """The LCM link, opened on first use (with its log, in the run folder if any)."""
        if self._link is None:
            lcm_log = None
            if self.config.log_lcm and self._transitions_dir is not None:
                self._transitions_dir.parent.mkdir(parents=True, exist_ok=True)
                stem = f"lcm-robot{self.index}" if self.index else "lcm"
                lcm_log = next_log_path(self._transitions_dir.parent, stem)
            self._link = RobotLink(
                self.adapter, self.config, lcm_log, self._log, RobotLimits.of(self.problem.factory)
            )
            if self.fit is not None:  # the design's Python runs while the loop waits
                self._link.on_wait = self.fit.grant
        return self._link

    def _log_of(self) -> TransitionLog | None:
        if self._transitions is None and self._transitions_dir is not None:
            self._transitions = TransitionLog.of(self._transitions_dir, self.problem)
        return self._transitions

    def statistics(self) -> dict[str, float]:
        """The link's counts and latencies (refusals by kind, the driver's counts of this
        run), the safety layer's counts, states found outside X and the robot time spent
        bringing the arm back into X."""
        stats = self.link.statistics() if self._link is not None else {}
        online = {}
        if self.fit is not None:
            online = {"online_updates": self.updates, "online_updates_taken": self.updates_taken}
            if self.fit.online.history:
                last = self.fit.online.history[-1]
                online["online_candidate_rms"] = last.candidate_rms
                online["online_current_rms"] = last.current_rms
            if isinstance(self.motion, DesignedMotion):
                online["designed_segments"] = self.motion.choices
                online["designed_misses"] = self.motion.misses
            if self.fit.coverage is not None:
                online.update({f"online_{k}": v for k, v in self.fit.coverage.figures().items()})
        return {
            **stats,
            **self.safety.statistics(),
            "outside_x": self.outside_x,
            "fallback_steps": self.fallback_steps,
            "authority_floored": self.authority_floored,
            "return_to_x_s": self.return_time_s,
            **online,
        }

    @property
    def authority_floored(self) -> int:
        """Commands whose correction's gain in v ``robot.authority_floor`` raised."""
        current = 0 if self._trust is None else self._trust.floored
        return self._floored_before + current

    def close(self) -> None:
        """Close the link, and the fit and the log unless they are shared (their owner
        closes those)."""
        if self.fit is not None and not self._shared:
            self.fit.close()
        if self._link is not None:
            self._link.close()
            self._link = None
        if self._transitions is not None and not self._shared_log:
            self._transitions.close()
            self._transitions = None

    # Collection ------------------------------------------------------------------------
    def collect(self, theta: np.ndarray | None, requests: RolloutRequests) -> RolloutBatch:
        """Run the requests' v_k and w_k on the robot with ``theta`` (see the class), with
        the process set for a real-time loop (:func:`real_time_collection`) meanwhile."""
        with real_time_collection():
            batch = self.collect_shard(theta, requests)
            self.finish_online()
            return batch

    def collect_shard(self, theta: np.ndarray | None, requests: RolloutRequests) -> RolloutBatch:
        """:meth:`collect` without setting the process up or finishing the fit's work: one
        robot's shard of a batch several robots collect (their :class:`RobotFleetWorker`
        does both, once). With a shared fit, the batch's learning is the fit owner's to
        start (:meth:`start_online`): this robot takes the law in use from the fit."""
        p = self.problem
        R, N = requests.num_rollouts, requests.num_steps
        batch = RolloutBatch.empty(R, N, len(self._box[0]), p.num_inputs, p.num_outputs)
        if theta is not None:
            self.law.SetTheta(self._law_context, theta)
        self._fallback[:] = False
        log = self._log_of()
        number = None if log is None else log.batch_number(batch_key(theta, requests.v, requests.w))
        first = 0 if number is None else self._restore(log, number, batch)
        if not self._shared:
            self.start_online(theta)
        else:
            self._join_online()
        status, arrived = self._return_to_x()
        with real_time_thread():
            self._collect_rows(batch, number, requests, first, status, arrived)
        return score_diverged_steps(batch, p.divergence_penalty)

    def _collect_rows(self, batch, number, requests, first, status, arrived) -> None:
        """Rollouts ``first``, ... of the batch, from ``status`` on (see the class)."""
        pending = None  # the step whose end status came: recorded once the next command is out
        for r in range(first, requests.num_rollouts):
            if self.coverage_certified or self.halt:  # the rest of the batch is not collected
                break
            batch.x[r, 0] = status.x
            for k in range(requests.num_steps):
                sent, stop = self._command(status, arrived, requests.v[r, k], requests.w[r, k])
                if pending is not None:
                    self._record(batch, number, *pending)
                if self.fit is not None:  # the next command follows what the fit finished
                    self._poll_fit()
                if stop is not None:
                    raise RobotSafetyStop(f"{stop}; the transitions so far are logged")
                end, arrived = self._wait_step(status)
                pending, status = (r, k, status, sent, end), end
        if pending is not None:
            self._record(batch, number, *pending)

    # Learning while the arm moves -------------------------------------------------------
    def start_online(self, theta: np.ndarray | None) -> None:
        """Before a batch: the fit's queue finished; on the first batch of this process,
        every valid transition already logged observed (a resumed run's); the law in use
        the last proposal taken, or the batch's theta while none has been (the learner's
        round fit is the run's result, but it was judged on no held-out transitions: on
        the robot only a proposal that beat the law in use replaces it); the trust from
        the coverage of every transition so far."""
        if self.fit is None:
            return
        log = self._log_of()
        if not self.fit.loaded:
            self.fit.loaded = True
            if log is not None:
                records = read_transitions(log.folder)
                for i in np.flatnonzero(records["valid"]):
                    self.fit.online.observe(records["x"][i], records["u"][i], records["x_next"][i])
            self.fit.refresh_coverage()
        for result in self.fit.wait():
            self._note(result)
        taken = [r for r in self.fit.online.history if r.accepted]
        if taken:
            self.law.SetTheta(self._law_context, self.fit.theta)
            self._log(
                f"the batch starts with the law taken at {taken[-1].transitions} transitions "
                "(the round's refit was judged on no held-out transitions)"
            )
        elif theta is not None:
            self.fit.use(theta)
        if self.fit.online.observed and self.fit.coverage is None:
            self.fit.refresh_coverage()
            self.fit.wait()
        self._trust_coverage()
        self._fit_version, self._taken_version = self.fit.version, self.fit.taken_version

    def _join_online(self) -> None:
        """A shard's start with a shared fit, once its owner started the batch: the law in
        use is the fit's, and so is the trust."""
        fit = self.fit
        self.law.SetTheta(self._law_context, fit.theta)
        self._trust_coverage()
        self._fit_version, self._taken_version = fit.version, fit.taken_version

    def finish_online(self) -> None:
        """After a batch: the proposals in flight, finished and noted (nothing is sent)."""
        for result in [] if self.fit is None else self.fit.wait():
            self._note(result)

    def _trust_coverage(self) -> None:
        coverage = None if self.fit is None else self.fit.coverage
        if self.config.trust_coverage and coverage is not None and coverage.num_samples:
            if self._trust is not None:
                self._floored_before += self._trust.floored
            self._trust = TrustedLinearCorrection(
                self.problem.parameterization, self.fit.theta, coverage, box=self._box,
                v_radius=self.problem.virtual_input_radius,
                authority_floor=self.config.authority_floor,
            )  # fmt: skip

    def _poll_fit(self) -> None:
        """Take what the fit's thread finished (a new law, a new coverage), whether this
        loop polled it or another robot's loop sharing the fit did."""
        result = self.fit.poll()
        self._follow_fit()
        if result is not None:
            self._note(result)

    def _follow_fit(self) -> None:
        """The fit's law in use and coverage, if either changed since this loop last
        looked; a new law ends the fallback (it was fitted on the run-away too)."""
        fit = self.fit
        if fit.version == self._fit_version:
            return
        self._fit_version = fit.version
        if fit.taken_version != self._taken_version:
            self._taken_version = fit.taken_version
            self.law.SetTheta(self._law_context, fit.theta)
            if self._fallback.any():
                self._fallback[:] = False
                taken = [r.transitions for r in fit.online.history if r.accepted]
                self._log(f"the proposal at {taken[-1]} transitions ends the fallback")
        self._trust_coverage()

    def _note(self, result: FitResult) -> None:
        record, coverage = result.record, result.coverage
        if record is None:
            return
        verdict = "taken" if record.accepted else "kept the law in use"
        figures = ""
        if coverage is not None:
            figures = (
                f"; visited rank {coverage.rank}/{coverage.num_design}, lambda_min "
                f"{coverage.min_eigenvalue:.3g}, condition {coverage.condition:.3g}"
            )
        if self._transitions_dir is not None:
            row = {**record.as_dict(), **({} if coverage is None else coverage.figures())}
            with (self._transitions_dir.parent / ONLINE_FILE).open("a", encoding="utf-8") as f:
                f.write(json.dumps(row) + "\n")
        target = self.config.coverage_target
        if (
            target
            and coverage is not None
            and not self.coverage_certified
            and coverage.rank == coverage.num_design
            and coverage.condition <= target
        ):
            self.fit.certified = (
                f"coverage certificate after {record.transitions} transitions: the Gram "
                f"matrix of the transitions learned from has full rank "
                f"{coverage.num_design} and condition {coverage.condition:.3g} <= "
                f"robot.coverage_target {target:g}; collection stops"
            )
            self._log(self.fit.certified)
        if self.on_update is not None and coverage is not None:
            self.on_update({**coverage.figures(), "updates_taken": self.updates_taken})
        self._log(
            f"update at {record.transitions} transitions: held-out rms "
            f"{record.candidate_rms:.4g} against {record.current_rms:.4g} in use, "
            f"{verdict}{figures}"
        )

    def _wait_step(self, status: RobotStatus) -> tuple[RobotStatus, float]:
        """The status dt after ``status`` (or the first after a re-synchronised clock:
        the motion then starts again from where the arm is)."""
        end, arrived = self.link.wait_until(
            status.time + self.problem.reference.dt - STEP_TOLERANCE
        )
        if self.link.resyncs != self._resyncs:
            self._resyncs = self.link.resyncs
            self.motion.restart()
        return end, arrived

    def _return_to_x(self) -> tuple[RobotStatus, float]:
        """The first status to arrive from now on, with the arm inside X's joint range:
        if it is outside, the nominal law (through the safety layer) follows the motion
        back to X's centre first (not recorded; the robot time it took is said and added
        to ``return_to_x_s``).

        Raises:
            RobotSafetyStop: if that takes longer than ``robot.return_timeout_s``.
        """
        link = self.link
        link.drain()
        status, arrived = link.wait_until(-np.inf)
        start = status.time
        while not self._inside_x(status.x):
            if status.time - start > self.config.return_timeout_s:
                raise RobotSafetyStop(
                    f"the nominal law did not bring the arm back into X within "
                    f"robot.return_timeout_s {self.config.return_timeout_s:g} s (state "
                    f"{np.round(status.x, 3).tolist()})"
                )
            q = status.x[: self.problem.num_inputs]
            self.motion.recentre(status.time, q)
            v = self.motion.virtual_input(status.time, self.problem.xi(status.x))
            u = self._nominal.CalcInput(self._nominal_context, status.x, v)
            _, u_send, stop = self.safety.command(status.time, status.x, u)
            link.send(status, arrived, u_send)
            if stop is not None:
                raise RobotSafetyStop(f"{stop} (bringing the arm back into X)")
            status, arrived = self._wait_step(status)
        if status.time > start:
            self.return_time_s += status.time - start
            self._log(
                f"brought the arm back into X with the nominal law in "
                f"{status.time - start:.2f} s of robot time"
            )
        return status, arrived

    def _inside_x(self, x: np.ndarray) -> bool:
        (low, high), q = self._q_box, x[: self.problem.num_inputs]
        return bool((q >= low).all() and (q <= high).all())

    def _command(self, status: RobotStatus, arrived: float, v_request, w) -> tuple:
        """Answer ``status`` at once: v = the motion's acceleration + ``v_request``,
        shortened to stay in V's ball; u = u_hat(x, v) + the motion's hold + ``w`` through
        the safety layer; returns ((xi, v, u_hat, u as logged), None or the reason to stop
        safely).

        v is where the correction is evaluated, and the correction is learned on X x V:
        the request's draw is shortened so that v stays in V wherever the motion's own
        acceleration leaves room (that acceleration is kept whole: clipped, the feedback
        that keeps the arm on its way let it leave X). The hold, alpha(x) times the
        integral action's offset, is the torque the motion adds against the model error
        the law has not learned yet, and stays out of v: the arm's achieved
        acceleration is the motion's (the hold cancels the error), so the correction is
        asked at the (x, v) the fit relabels its rows to, not at the model error's offset
        (5-8 rad/s^2 a joint on the arm's stand-in until the correction has learned it,
        against V's radius 3), where the trust would blend it away. Under the nominal law
        and inside V's ball the command is the same as with the hold inside v.
        """
        p, x = self.problem, status.x
        self._check_x(status)
        xi = p.xi(x)
        acceleration, hold = self.motion.virtual_input_parts(status.time, xi)
        v = step_within_ball(acceleration, v_request, p.virtual_input_radius)
        # The nominal model at x, evaluated once: u_m = beta + alpha v, and the filter's.
        beta, alpha = decoupling = self.safety.filter.CalcDecoupling(x)
        w = w + alpha @ hold
        fallback = self._fallback
        falling_back = bool(fallback.any())  # one reduction on the common path: none
        if falling_back and fallback.all() and self._trust is None:
            self.fallback_steps += 1
            u_hat, correction = beta + alpha @ v, None
        else:
            if self._trust is not None:  # the correction blended away from the data
                correction, _ = self._trust.trusted(x, v, alpha)
                u_hat = beta + alpha @ v + correction
            else:
                u_hat = self.law.CalcInput(self._law_context, x, v)
                correction = self.law.CalcCorrection(self._law_context)
            taken = self._taken_away(x, correction) if falling_back else None
            if taken is not None and taken.any():  # a run-away joint's correction
                self.fallback_steps += 1
                u_hat, correction = u_hat - taken, correction - taken
            u_hat, correction = self.safety.bounded(u_hat, correction)
            if self._trust is None:  # an untrusted correction is not the filter's model
                correction = None
        u, u_send, stop = self.safety.command(status.time, x, u_hat + w, correction, decoupling)
        self.link.send(status, arrived, u_send)
        return (xi, v, u_hat, u), stop

    def _taken_away(self, x: np.ndarray, correction: np.ndarray) -> np.ndarray:
        """The part of ``correction`` the fallback takes away at ``x``: each falling-back
        joint's; with the trust, only where it pushes that joint further out (the sign of
        its rate). A correction that pulls the joint back stays: measured on the stand-in,
        the wrist's learned gravity torque (-0.2 to -0.6 N m) taken away beyond X let the
        nominal model's gravity error carry the joint 0.5 rad further out over 4 s, the
        motion's braking (-6 rad/s^2 on its 0.01-0.02 kg m^2) too weak to stop it."""
        fallback = self._fallback
        if self._trust is not None:
            fallback = fallback & (correction * x[len(fallback) :] > 0)
        return np.where(fallback, correction, 0.0)

    def _record(self, batch, number, r, k, status, sent, end) -> None:
        """Step k of rollout r, from ``status`` to ``end``, into the batch and the log."""
        p = self.problem
        xi, v, u_hat, u = sent
        valid = abs(end.time - status.time - p.reference.dt) <= STEP_TOLERANCE
        loss = float(p.reference.loss(xi, p.xi(end.x), v))
        batch.v[r, k], batch.u_hat[r, k], batch.u[r, k] = v, u_hat, u
        batch.x[r, k + 1], batch.loss[r, k] = end.x, loss
        batch.valid[r, k] = batch.scored[r, k] = valid
        if valid and self.fit is not None:
            self.fit.observe(status.x, u, end.x)
        if self._transitions is not None:
            self._transitions.append(
                number, r, k, status.time, valid, x=status.x, v=v, u_hat=u_hat, u=u,
                x_next=end.x, loss=loss,
            )  # fmt: skip

    def _restore(self, log: TransitionLog, number: int, batch: RolloutBatch) -> int:
        """Fill the batch's leading whole rows from the log (the last collection of each
        row); the number of rows filled."""
        records, N = log.records_of(number), batch.v.shape[1]
        done = 0
        while done < batch.num_rollouts:
            index = np.flatnonzero(records["row"] == done)[-N:]
            if len(index) < N or not np.array_equal(records["step"][index], np.arange(N)):
                break
            batch.x[done, 0] = records["x"][index[0]]
            batch.x[done, 1:] = records["x_next"][index]
            for name in ("v", "u_hat", "u", "loss"):
                getattr(batch, name)[done] = records[name][index]
            batch.valid[done] = batch.scored[done] = records["valid"][index]
            done += 1
        if done:
            self.resumed_transitions += done * N
            self._log(f"resumed a batch: {done * N} transitions of it were already logged")
        return done

    def _beyond(self, joint: int, position: float) -> str:
        """How far ``position`` of ``joint`` lies outside X's range of it, for the log."""
        low, high = self._box[0][joint], self._box[1][joint]
        distance = low - position if position < low else position - high
        return (
            f"{distance:.3f} rad beyond X's [{low:g}, {high:g}] (more than "
            f"robot.fallback_margin {self.config.fallback_margin:g} rad)"
        )

    def _check_x(self, status: RobotStatus) -> None:
        """Recentre the motion beyond X's joint box by more than ``robot.recentre_margin``
        (count every state outside it, ``outside_x``); take the correction of a joint
        further out than ``robot.fallback_margin`` away (the nominal law on that input):
        with the trust, only while it still moves away from X, and in :meth:`_command` only
        where its correction pushes it that way (the law there is the nearest
        state's in X, so a state out there is no sign of a fit that extrapolates; a stalled
        joint gets the law that can bring it back, the nominal law alone could not move the
        light wrist against its friction); without, until the next proposal taken or the
        batch's end."""
        if self._inside_x(status.x):  # nothing to do (most states): no joint beyond X
            if self._trust is not None:
                self._fallback[:] = False
            return
        x, (low, high) = status.x, self._box
        q_count = len(x) // 2
        q, rate, far = x[:q_count], x[q_count:], self.config.fallback_margin
        beyond_low, beyond_high = q < low[:q_count] - far, q > high[:q_count] + far
        if self._trust is not None:
            running_away = (beyond_low & (rate < 0)) | (beyond_high & (rate > 0))
            for joint in np.flatnonzero(running_away & ~self._fallback):
                self._log(
                    f"fallback: joint {joint + 1} is at {q[joint]:.3f} rad, "
                    f"{self._beyond(joint, q[joint])} and moving away at t={status.time:.3f} "
                    "s; its correction is taken away while it does, where it pushes the "
                    "joint further out"
                )
            self._fallback[:] = running_away
        if np.any(q < low[:q_count]) or np.any(q > high[:q_count]):
            self.outside_x += 1
            near = self.config.recentre_margin
            if np.any(q < low[:q_count] - near) or np.any(q > high[:q_count] + near):
                self.motion.recentre(status.time, q)
            if self._trust is None:
                until = (
                    "the next proposal taken (learning goes on)"
                    if self.fit is not None
                    else "the end of this batch"
                )
                for joint in np.flatnonzero((beyond_low | beyond_high) & ~self._fallback):
                    self._fallback[joint] = True
                    self._log(
                        f"fallback: joint {joint + 1} is at {q[joint]:.3f} rad, "
                        f"{self._beyond(joint, q[joint])} at t={status.time:.3f} s; its "
                        f"correction is taken away until {until}"
                    )
