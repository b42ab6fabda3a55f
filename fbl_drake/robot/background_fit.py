"""Least squares learned while the arm moves: the online fit's costly steps in a thread
beside the robot's real-time loop."""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from fbl_drake.bases.linear_correction import LinearCorrection
from fbl_drake.learning.online_least_squares import Coverage, OnlineLeastSquares, UpdateRecord
from fbl_drake.learning.problem import LinearizationProblem
from fbl_drake.robot.robot_config import RobotConfig

#: Rows observed between two hand-overs to the thread (each costs p^2 flops a row there).
ABSORB_EVERY = 100
#: How much nicer than the loop the fit's and the design's threads are.
THREAD_NICENESS = 10
#: The design thread's turn: how long it may run Python once a loop starts waiting for a
#: status (s), well under the shortest status period it meets (0.5 ms at 10 x real time).
TURN_S = 2e-4
#: The longest the design's thread waits for a turn (s): with no loop waiting for statuses
#: (between batches) it goes on at this pace.
TURN_TIMEOUT = 0.01


def _lower_priority() -> None:
    """This thread scheduled as time-shared (not the real-time policy of a loop that
    started it, :func:`~fbl_drake.robot.robot_rollout_worker.real_time_thread`) with its
    nice value raised by ``THREAD_NICENESS`` (Linux schedules threads alone): the robot's
    loop and the robot's own process go first."""
    thread = threading.get_native_id()
    try:
        if os.sched_getscheduler(thread) != os.SCHED_OTHER:
            os.sched_setscheduler(thread, os.SCHED_OTHER, os.sched_param(0))
        os.setpriority(os.PRIO_PROCESS, thread, THREAD_NICENESS)
    except (AttributeError, OSError):  # not Linux, or not allowed: the default priority
        pass


@dataclass(frozen=True)
class FitResult:
    """What the thread finished: the record of a proposal (None when it only absorbed
    rows), the accepted theta (None if the proposal was not taken) and the coverage after
    it (None when it only absorbed rows)."""

    record: UpdateRecord | None
    theta: np.ndarray | None
    coverage: Coverage | None


class BackgroundFit:
    """An :class:`OnlineLeastSquares` whose absorbing, fitting and coverage run in one
    worker thread, in the order they were asked for, while the loop's thread observes
    transitions and polls for results.

    The loop's thread calls :meth:`observe` after each valid transition (the relabelling,
    about 30 us for the arm) and :meth:`poll` before each command; every
    ``ABSORB_EVERY`` transitions the rows are handed over, and every ``update_every`` a
    proposal is queued with the most recent ``holdout`` transitions and the law in use's
    theta as the loop's thread knows it then. A proposal is a p^3 fit and a coverage (about
    2 s for the arm's p = 1,968, one BLAS thread), in numpy's LAPACK, which runs without
    Python's global interpreter lock.

    Several robots' loops may share one fit, each in a thread of its own: observing and
    polling hold a lock, each finished result is returned to one caller, and every loop
    follows the law in use and the coverage by :attr:`version` (which every result that
    changes either raises) rather than by the results it polled itself.

    Args:
        online: the fit (its ``update_every``, ``holdout`` and grid).
        rng: draws each coverage's leverage sketch.
    """

    def __init__(self, online: OnlineLeastSquares, rng: np.random.Generator):
        self.online = online
        self._rng = rng
        self._pool = ThreadPoolExecutor(1, "fbl-online-fit", initializer=_lower_priority)
        self._pending: list[Future] = []
        self._design_pool = ThreadPoolExecutor(1, "fbl-design", initializer=_lower_priority)
        self._turn, self._granted, self._closed = threading.Event(), -np.inf, False
        self._lock = threading.Lock()
        self.coverage: Coverage | None = None
        #: Raised by every result that changes the law in use or the coverage.
        self.version = 0
        #: Raised by every proposal taken (a new law fitted on what the arms did since).
        self.taken_version = 0
        #: Proposals judged and proposals taken so far, over every loop sharing the fit.
        self.updates = self.updates_taken = 0
        #: Why collection stopped on a coverage certificate (None: it has not).
        self.certified: str | None = None
        #: The transitions already logged were observed (by the first batch of a run).
        self.loaded = False

    @classmethod
    def of(
        cls,
        problem: LinearizationProblem,
        config: RobotConfig,
        ridge_grid: np.ndarray | None,
        seed: int,
    ) -> BackgroundFit | None:
        """The fit of learning while the arm moves: with the least-squares learner's
        ``ridge_grid``, ``robot.update_every`` > 0 and a correction linear in theta; None
        otherwise (the law then changes only between batches)."""
        if (
            ridge_grid is None
            or not config.update_every
            or not isinstance(problem.parameterization, LinearCorrection)
        ):
            return None
        online = OnlineLeastSquares(problem, config.update_every, config.update_holdout, ridge_grid)
        return cls(online, np.random.default_rng([seed, 23]))

    @property
    def theta(self) -> np.ndarray:
        """The law in use's parameters, as the loop's thread knows them."""
        return self.online.theta

    def use(self, theta: np.ndarray) -> None:
        """Make ``theta`` the law in use (a learner's fit between batches)."""
        self.online.theta = np.asarray(theta, float).copy()

    def observe(self, x: np.ndarray, u: np.ndarray, x_next: np.ndarray) -> None:
        """One valid transition; hands rows (and a proposal, when due) to the thread."""
        online = self.online
        with self._lock:
            online.observe(x, u, x_next)
            if online.update_due:
                self._submit(online.take_holdout())
            elif online.observed % ABSORB_EVERY == 0:
                self._submit(None)

    def refresh_coverage(self) -> None:
        """Queue the rows observed so far and a coverage of them (no proposal)."""
        with self._lock:
            self._submit(None, coverage=True)

    def _submit(self, holdout, coverage: bool = False) -> None:
        rows = self.online.take_rows()
        theta = self.online.theta.copy()
        self._pending.append(self._pool.submit(self._work, rows, holdout, theta, coverage))

    def _work(self, rows, holdout, theta, coverage: bool) -> FitResult:
        online = self.online
        online.absorb(*rows)
        if holdout is None:
            return FitResult(None, None, online.coverage(self._rng) if coverage else None)
        fit, record = online.propose(*holdout, theta)
        return FitResult(record, None if fit is None else fit.theta, online.coverage(self._rng))

    def poll(self) -> FitResult | None:
        """The oldest finished result with a proposal or a coverage (its theta, if taken,
        becomes the law in use; its coverage the current one), or None; never waits.

        Raises:
            Whatever the thread raised.
        """
        with self._lock:
            while self._pending and self._pending[0].done():
                result = self._pending.pop(0).result()
                if result.coverage is not None:
                    self.coverage = result.coverage
                if result.theta is not None:
                    self.online.theta = result.theta
                    self.taken_version += 1
                if result.record is not None:
                    self.updates += 1
                    self.updates_taken += int(result.record.accepted)
                if result.record is not None or result.coverage is not None:
                    self.version += 1
                    return result
        return None

    def wait(self) -> list[FitResult]:
        """Every queued result, waited for (between batches, nothing to send)."""
        results = []
        while self._pending:
            with self._lock:
                first = self._pending[0] if self._pending else None
            if first is None:
                break
            first.result()
            result = self.poll()
            if result is not None:
                results.append(result)
        return results

    def design(self, choose: Callable[[], int | None]) -> Future:
        """Run ``choose`` (a choice among candidate motions, :class:`DesignedMotion`'s) in
        the design thread, beside the fit's: a proposal takes seconds, a choice must be
        ready within a segment. ``choose`` calls :meth:`pause` between its pieces."""
        return self._design_pool.submit(choose)

    def grant(self) -> None:
        """Called by a robot's loop as it starts waiting for a status: the design's thread
        may run its Python for the next ``TURN_S`` (:meth:`pause`)."""
        self._granted = time.perf_counter()
        self._turn.set()

    def pause(self) -> None:
        """In the design's thread, between two pieces of its Python (each well under
        ``TURN_S``): go on within a turn, else wait for the next (at most
        ``TURN_TIMEOUT``). Python runs one thread at a time: a loop whose status arrives
        while this thread runs Python waits for the interpreter, up to the switch interval
        and again at each call that releases it, which put the 99th percentile of the
        learner's latency at 7 ms on the commands whose path met the design's work
        (0.95 ms on the others; the arm on the stand-in at 3 x real time, 2 cores)."""
        if self._closed or time.perf_counter() - self._granted < TURN_S:
            return
        self._turn.clear()
        self._turn.wait(TURN_TIMEOUT)

    def close(self) -> None:
        self._closed = True  # a choice under way finishes without waiting for turns
        self._turn.set()
        self._design_pool.shutdown(wait=True, cancel_futures=True)
        self._pool.shutdown(wait=True, cancel_futures=True)
