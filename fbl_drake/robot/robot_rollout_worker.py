"""Rollouts on a robot over LCM: transitions along the robot's own motion."""

from __future__ import annotations

import gc
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from fbl_drake.diagrams.learned_law import LearnedLaw
from fbl_drake.learning.problem import LinearizationProblem
from fbl_drake.learning.rollout_batch import RolloutBatch, score_diverged_steps
from fbl_drake.learning.rollout_requests import RolloutRequests
from fbl_drake.learning.rollout_worker import RolloutWorker
from fbl_drake.robot.exploratory_motion import ExploratoryMotion
from fbl_drake.robot.iiwa_adapter import IiwaTorqueAdapter
from fbl_drake.robot.robot_adapter import RobotAdapter, RobotStatus
from fbl_drake.robot.robot_config import RobotConfig
from fbl_drake.robot.robot_link import RobotLink, _stderr, next_log_path
from fbl_drake.robot.transition_log import TransitionLog, batch_key

#: Two statuses this far from dt apart still make one step (s): utime is in microseconds.
STEP_TOLERANCE = 2e-6


class RobotSafetyStop(RuntimeError):
    """A joint came within ``robot.safety_margin`` of its limit: collection stopped."""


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

    Safety: the correction is clipped to ``robot.max_correction`` times the family's
    input scale (a change of joint acceleration of that many rad/s² at most: a wild fit
    cannot fling the light wrist; counted, ``correction_clipped``, and logged as sent); a
    state outside X's joint range sends the motion back to X's centre (counted,
    ``outside_x``); one further out than ``robot.fallback_margin`` (a learned law that
    does not hold the arm: a fit extrapolating from too few transitions) switches the rest
    of the batch to the nominal law (counted, ``fallback_steps``; those steps log the
    nominal's u_hat, which least squares learns from as from any other, while a policy
    gradient sees a behaviour that was not its own); a joint within ``robot.safety_margin`` of its limit stops collection
    (:class:`RobotSafetyStop`, naming the joint; the robot's driver then holds the arm on
    its watchdog). Commands are clipped to the family's effort limits before they are sent
    (the logged u_k is the law's, as in simulation, where the plant clips).

    Args:
        problem: the learning problem (its nominal model, correction, reference model, X).
        config: the bus and the motion (``robot.*``).
        transitions_dir: where transitions are appended (None: not logged).
        adapter: the robot's protocol (default: Drake's iiwa protocol, torque only).
        seed: the seed of the motion's targets.
        log: where the worker's messages go (stderr).
    """

    def __init__(
        self,
        problem: LinearizationProblem,
        config: RobotConfig,
        transitions_dir: str | os.PathLike | None = None,
        adapter: RobotAdapter | None = None,
        seed: int = 0,
        log: Callable[[str], None] = _stderr,
    ):
        self.problem, self.config = problem, config.validate()
        self.adapter = adapter or IiwaTorqueAdapter(problem.num_inputs)
        self._transitions_dir = None if transitions_dir is None else Path(transitions_dir)
        self._log, self._seed = log, seed
        self.law = LearnedLaw(problem.make_controller("nominal"), problem.parameterization)
        self._law_context = self.law.CreateDefaultContext()
        self._nominal = LearnedLaw(problem.make_controller("nominal"))
        self._nominal_context = self._nominal.CreateDefaultContext()
        self._fallback = False
        box = problem.state_box
        y_low = np.asarray(problem.factory.output_map(np.asarray(box.low)), float)
        y_high = np.asarray(problem.factory.output_map(np.asarray(box.high)), float)
        self._box = (np.asarray(box.low), np.asarray(box.high))
        self.motion = ExploratoryMotion(
            problem.reference,
            y_low,
            y_high,
            rate_limit=float(np.max(self._box[1][len(y_low) :])),
            rng=np.random.default_rng([seed, 19]),
            target_period=config.target_period,
            gain=config.motion_gain,
            integral=config.motion_integral,
        )
        self._link: RobotLink | None = None
        self._transitions: TransitionLog | None = None
        self.outside_x = self.fallback_steps = self.correction_clipped = 0
        self.resumed_transitions = 0

    # Connection ------------------------------------------------------------------------
    @property
    def link(self) -> RobotLink:
        """The LCM link, opened on first use (with its log, in the run folder if any)."""
        if self._link is None:
            lcm_log = None
            if self.config.log_lcm and self._transitions_dir is not None:
                self._transitions_dir.parent.mkdir(parents=True, exist_ok=True)
                lcm_log = next_log_path(self._transitions_dir.parent)
            self._link = RobotLink(self.adapter, self.config, lcm_log, self._log)
        return self._link

    def _log_of(self) -> TransitionLog | None:
        if self._transitions is None and self._transitions_dir is not None:
            self._transitions = TransitionLog(
                self._transitions_dir,
                len(self._box[0]),
                self.problem.num_inputs,
                meta={"system": self.problem.factory.name, "dt": self.problem.reference.dt},
                num_outputs=self.problem.num_outputs,
            )
        return self._transitions

    def statistics(self) -> dict[str, float]:
        """The link's counts and latencies, and states found outside X."""
        stats = self.link.statistics() if self._link is not None else {}
        return {
            **stats,
            "outside_x": self.outside_x,
            "fallback_steps": self.fallback_steps,
            "correction_clipped": self.correction_clipped,
        }

    def close(self) -> None:
        if self._link is not None:
            self._link.close()
            self._link = None
        if self._transitions is not None:
            self._transitions.close()
            self._transitions = None

    # Collection ------------------------------------------------------------------------
    def collect(self, theta: np.ndarray | None, requests: RolloutRequests) -> RolloutBatch:
        """Run the requests' v_k and w_k on the robot with ``theta`` (see the class).

        Python's cyclic garbage collector is paused meanwhile (and run once after): a
        collection in the middle of a step would delay that step's command.
        """
        enabled = gc.isenabled()
        gc.disable()
        try:
            return self._collect(theta, requests)
        finally:
            if enabled:
                gc.enable()
                gc.collect()

    def _collect(self, theta: np.ndarray | None, requests: RolloutRequests) -> RolloutBatch:
        p = self.problem
        R, N = requests.num_rollouts, requests.num_steps
        batch = RolloutBatch.empty(R, N, len(self._box[0]), p.num_inputs, p.num_outputs)
        if theta is not None:
            self.law.SetTheta(self._law_context, theta)
        self._fallback = False
        log = self._log_of()
        number = None if log is None else log.batch_number(batch_key(theta, requests.v, requests.w))
        first = 0 if number is None else self._restore(log, number, batch)
        status, arrived = self._next_status()
        pending = None  # the step whose end status came: recorded once the next command is out
        for r in range(first, R):
            batch.x[r, 0] = status.x
            for k in range(N):
                sent = self._command(status, arrived, requests.v[r, k], requests.w[r, k])
                if pending is not None:
                    self._record(batch, number, *pending)
                end, arrived = self.link.wait_until(status.time + p.reference.dt - STEP_TOLERANCE)
                pending, status = (r, k, status, sent, end), end
        if pending is not None:
            self._record(batch, number, *pending)
        return score_diverged_steps(batch, p.divergence_penalty)

    def _next_status(self) -> tuple[RobotStatus, float]:
        """The first status to arrive from now on (a batch starts wherever the arm is)."""
        link = self.link
        link.poll(0.0)
        after = -np.inf if link.latest is None else link.latest.time + STEP_TOLERANCE
        return link.wait_until(after)

    def _command(self, status: RobotStatus, arrived: float, v_request, w) -> tuple:
        """Answer ``status`` at once: v = the motion's + ``v_request``, u = u_hat + ``w``
        (sent clipped to the effort limits); returns (xi, v, u_hat, u)."""
        p, x = self.problem, status.x
        self._check_safety(status)
        xi = p.xi(x)
        v = self.motion.virtual_input(status.time, xi) + v_request
        if self._fallback:
            self.fallback_steps += 1
            u_hat = self._nominal.CalcInput(self._nominal_context, x, v)
        else:
            u_hat = self._bounded(self.law.CalcInput(self._law_context, x, v))
        u = u_hat + w
        limits = p.factory.effort_limits
        self.link.send(status, arrived, u if limits is None else np.clip(u, -limits, limits))
        return xi, v, u_hat, u

    def _bounded(self, u_hat: np.ndarray) -> np.ndarray:
        """u_hat with its correction clipped to ``robot.max_correction`` x the input scale
        (counted in ``correction_clipped``)."""
        correction = self.law.CalcCorrection(self._law_context)
        bound = self.config.max_correction * self.problem.input_scale
        clipped = np.clip(correction, -bound, bound)
        if np.any(clipped != correction):
            self.correction_clipped += 1
            return u_hat - correction + clipped
        return u_hat

    def _record(self, batch, number, r, k, status, sent, end) -> None:
        """Step k of rollout r, from ``status`` to ``end``, into the batch and the log."""
        p = self.problem
        xi, v, u_hat, u = sent
        valid = abs(end.time - status.time - p.reference.dt) <= STEP_TOLERANCE
        loss = float(p.reference.loss(xi, p.xi(end.x), v))
        batch.v[r, k], batch.u_hat[r, k], batch.u[r, k] = v, u_hat, u
        batch.x[r, k + 1], batch.loss[r, k] = end.x, loss
        batch.valid[r, k] = batch.scored[r, k] = valid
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

    def _check_safety(self, status: RobotStatus) -> None:
        """Recentre the motion outside X's joint box; stop near a joint limit."""
        x, (low, high) = status.x, self._box
        q_count = len(x) // 2
        q = x[:q_count]
        if np.any(q < low[:q_count]) or np.any(q > high[:q_count]):
            self.outside_x += 1
            self.motion.recentre(status.time, q)
            far = self.config.fallback_margin
            if not self._fallback and (
                np.any(q < low[:q_count] - far) or np.any(q > high[:q_count] + far)
            ):
                self._fallback = True
                self._log(
                    f"fallback: the arm left X by more than robot.fallback_margin {far:g} rad "
                    f"at t={status.time:.3f} s; the rest of this batch runs the nominal law"
                )
        limits = self.problem.factory.position_limits
        if limits is None:
            return
        margin = self.config.safety_margin
        near = (q < limits[0] + margin) | (q > limits[1] - margin)
        if near.any():
            j = int(np.argmax(near))
            names = self.problem.factory.state_names() or ()
            name = names[j] if j < len(names) else f"joint {j}"
            raise RobotSafetyStop(
                f"safety stop: {name} at {q[j]:.4f} rad is within robot.safety_margin "
                f"{margin:g} rad of its limits [{limits[0][j]:.4f}, {limits[1][j]:.4f}]; the "
                "robot's watchdog holds the arm, the transitions so far are logged"
            )
