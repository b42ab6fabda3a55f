"""The base of rollout workers that run a batch in shards on several workers (processes,
Ray actors): :class:`ShardedRolloutWorker`."""

from __future__ import annotations

import abc
import warnings
from typing import Any, ClassVar

import numpy as np

from fbl_drake import checks
from fbl_drake.learning.problem import CONTROLLERS, LinearizationProblem
from fbl_drake.learning.rollout_batch import RolloutBatch, merge_shards
from fbl_drake.learning.rollout_requests import RolloutRequests
from fbl_drake.learning.rollout_worker import RolloutWorker


class RolloutWorkerError(RuntimeError):
    """A worker (process, actor) could not start, or every worker is lost."""


class WorkerLostWarning(RuntimeWarning):
    """A worker died or stopped answering; its rollouts ran on the others."""


class LostWorker(Exception):
    """A backend's word that a worker is gone: raised by ``_submit``, returned as the
    answer of ``_gather``.

    Args:
        reason: what happened (``it died``), for the warning and :attr:`lost`.
    """

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


class ShardedRolloutWorker(RolloutWorker):
    """Runs a batch's rollouts on ``num_workers`` workers, one contiguous shard each, and
    merges the shards into the batch a :class:`SerialRolloutWorker` gives, bit for bit:
    every worker runs ``SerialRolloutWorker.collect_shard`` on its shard and randomness is
    all in the requests.

    This base owns everything but the transport: the settings every backend shares, which
    workers are alive, the split of the requests (``np.array_split``: sizes differing by
    at most one, larger first), the retry of a lost worker's shard on the workers left,
    raising a worker's error again here, the merge (``merge_shards``) and closing.

    Failures: an error raised in a worker is raised again by :meth:`collect` (the workers
    stay usable); a worker that dies or, with ``call_timeout_s``, stops answering is
    reported with a :class:`WorkerLostWarning`, recorded in :attr:`lost`, and its shard
    runs again, split over the workers left (completed shards are kept); with none left
    :class:`RolloutWorkerError` is raised. Any other exception during a call
    (``KeyboardInterrupt``) stops every worker before it propagates.

    A backend is one small class. Its constructor calls ``super().__init__`` and starts
    its workers (``len(self._alive)`` of them, indices from 0); it names them in
    :attr:`unit`, :attr:`noun` and :attr:`plural` and implements how a shard is submitted
    and gathered and how workers stop:

    - ``_submit(index, theta, shard)``: start ``collect_shard(theta, shard)`` on worker
      ``index`` (the base runs one shard per worker at a time); raise :class:`LostWorker`
      if the worker is gone;
    - ``_gather(indices, timeout_s)``: wait up to ``timeout_s`` (None: for ever) for at
      least one of the running workers ``indices``; return ``(index, answer)`` for each
      that answered: the shard's :class:`RolloutBatch`, the exception raised in the worker
      or a :class:`LostWorker`. An empty list means none answered in time;
    - ``_kill(index)``: stop a lost worker at once;
    - ``_shutdown(graceful)``: stop every worker (``graceful``: on :meth:`close`, ask
      first; else at once).

    Args:
        problem: the learning problem the workers build their serial workers from.
        num_workers: the number of workers (an integer >= 1).
        controller: ``learned``, ``nominal`` or ``ideal``: whose training diagram runs.
        call_timeout_s: a worker that has not answered a call within this many seconds is
            stopped and counted as lost (None: wait for ever).
        worker_options: keyword arguments of :class:`SerialRolloutWorker` for the
            workers' serial workers (``divergence_penalty`` is also the merge's).

    Raises:
        ValueError: for a bad ``num_workers``, ``controller`` or ``call_timeout_s``.
    """

    #: The name of one worker in messages (``rollout worker process``, ``Ray actor``).
    unit: ClassVar[str]
    #: One worker, in short (``process``), and several (``processes``).
    noun: ClassVar[str]
    plural: ClassVar[str]

    def __init__(
        self,
        problem: LinearizationProblem,
        num_workers: int,
        controller: str,
        call_timeout_s: float | None,
        worker_options: dict[str, Any],
    ):
        num_workers = checks.integer("num_workers", num_workers, 1)
        checks.one_of("controller", controller, CONTROLLERS)
        if call_timeout_s is not None:
            checks.greater_than("call_timeout_s", call_timeout_s, 0)
        self.controller = controller
        self.call_timeout_s = call_timeout_s
        self.divergence_penalty = float(
            worker_options.get("divergence_penalty", problem.divergence_penalty)
        )
        #: Messages of the workers lost so far (died or timed out), oldest first.
        self.lost: list[str] = []
        self._closed = False
        self._alive = [True] * num_workers

    # Public ----------------------------------------------------------------------------
    @property
    def num_workers(self) -> int:
        """Workers alive and serving."""
        return sum(self._alive)

    def collect(self, theta: np.ndarray | None, requests: RolloutRequests) -> RolloutBatch:
        if self._closed:
            raise RolloutWorkerError(f"this {type(self).__name__} is closed")
        try:
            done, error = self._run_shards(theta, requests)
        except BaseException:
            # Interrupted mid-call (Ctrl-C) or every worker lost: answers may be in flight,
            # so the workers cannot be reused. Stop every one, then propagate.
            self._stop(graceful=False)
            raise
        if error is not None:
            raise error
        done.sort(key=lambda item: item[0])
        return merge_shards([shard for _, shard in done], self.divergence_penalty)

    def close(self) -> None:
        """Ask every worker to stop, and make sure it does; safe to call twice."""
        self._stop(graceful=True)

    def __getstate__(self):
        raise TypeError(
            f"a {type(self).__name__} holds {self.plural} and does not pickle; send the "
            "LinearizationProblem and build a worker where it is needed"
        )

    # What a backend implements ------------------------------------------------------------
    @abc.abstractmethod
    def _submit(self, index: int, theta: np.ndarray | None, shard: RolloutRequests) -> None:
        """Start ``collect_shard(theta, shard)`` on worker ``index``."""

    @abc.abstractmethod
    def _gather(
        self, indices: list[int], timeout_s: float | None
    ) -> list[tuple[int, RolloutBatch | BaseException]]:
        """The answers of those of the running workers ``indices`` that answer first."""

    @abc.abstractmethod
    def _kill(self, index: int) -> None:
        """Stop the lost worker ``index`` at once."""

    @abc.abstractmethod
    def _shutdown(self, graceful: bool) -> None:
        """Stop every worker."""

    def _lost_message(self, index: int, reason: str) -> str:
        """What :attr:`lost` records of worker ``index`` (after ``_kill``)."""
        return f"{self.unit} {index} is lost: {reason}"

    # Private ---------------------------------------------------------------------------
    def _stop(self, graceful: bool) -> None:
        if not self._closed:
            self._closed = True
            self._shutdown(graceful)
            self._alive = [False] * len(self._alive)

    def _live(self) -> list[int]:
        return [i for i, alive in enumerate(self._alive) if alive]

    def _run_shards(
        self, theta: np.ndarray | None, requests: RolloutRequests
    ) -> tuple[list[tuple[int, RolloutBatch]], BaseException | None]:
        """(first rollout index, shard batch) of every shard, after retries, and the first
        error raised in a worker (None if none was). The first round splits the requests
        into one contiguous shard per worker; the shard of a worker lost on the way is
        split again over the workers left."""
        done: list[tuple[int, RolloutBatch]] = []
        pending, error = [slice(0, requests.num_rollouts)], None
        while pending and error is None:
            live = self._live()
            if not live:
                raise RolloutWorkerError(f"every {self.unit} is lost; the last: {self.lost[-1]}")
            queue = [part for whole in pending for part in _split(whole, len(live))]
            pending = []
            error = self._run_round(theta, requests, queue, done, pending)
        return done, error

    def _run_round(
        self,
        theta: np.ndarray | None,
        requests: RolloutRequests,
        queue: list[slice],
        done: list[tuple[int, RolloutBatch]],
        pending: list[slice],
    ) -> BaseException | None:
        """Run the shards of ``queue``, each on the next free live worker; file the answers
        in ``done`` and the shards of lost workers in ``pending``. After an error in a
        worker the running shards are drained (so that the workers can serve the next
        call) and no more are started; the first error is returned."""
        jobs: dict[int, slice] = {}
        error = None
        while queue or jobs:
            for index in self._live():
                if queue and index not in jobs:
                    part = queue.pop(0)
                    try:
                        self._submit(index, theta, _shard(requests, part))
                        jobs[index] = part
                    except LostWorker as lost:
                        self._lose(index, lost.reason)
                        pending.append(part)
            if not jobs:  # no worker left to run the queue: the next round decides
                pending.extend(queue)
                break
            first = self._file(self._gather(list(jobs), self.call_timeout_s), jobs, done, pending)
            error = error or first
            if error is not None:
                queue.clear()
        return error

    def _file(
        self,
        answers: list[tuple[int, RolloutBatch | BaseException]],
        jobs: dict[int, slice],
        done: list[tuple[int, RolloutBatch]],
        pending: list[slice],
    ) -> BaseException | None:
        """File ``answers`` (none: every running worker timed out); the first error."""
        if not answers:
            for index in list(jobs):
                self._lose(index, f"it did not answer within {self.call_timeout_s} s")
                pending.append(jobs.pop(index))
            return None
        error = None
        for index, answer in answers:
            part = jobs.pop(index)
            if isinstance(answer, LostWorker):
                self._lose(index, answer.reason)
                pending.append(part)
            elif isinstance(answer, BaseException):
                error = error or answer
            else:
                done.append((part.start, answer))
        return error

    def _lose(self, index: int, reason: str) -> None:
        if not self._alive[index]:
            return
        self._alive[index] = False
        self._kill(index)
        message = self._lost_message(index, reason)
        self.lost.append(message)
        remaining = self.num_workers
        warnings.warn(
            f"{message}; its rollouts run again on the {remaining} remaining {self.plural}"
            if remaining
            else f"{message}; no {self.noun} remains",
            WorkerLostWarning,
            stacklevel=6,  # the caller of collect (for a loss found by _gather)
        )


def _split(whole: slice, count: int) -> list[slice]:
    """``whole`` in ``min(count, its length)`` contiguous slices cut by ``np.array_split``
    (sizes differing by at most one, larger first); an empty ``whole`` stays one slice."""
    indices = np.arange(whole.start, whole.stop)
    if indices.size == 0:
        return [whole]
    parts = np.array_split(indices, min(count, indices.size))
    return [slice(int(part[0]), int(part[-1]) + 1) for part in parts]


def _shard(requests: RolloutRequests, part: slice) -> RolloutRequests:
    return RolloutRequests(requests.x0[part], requests.v[part], requests.w[part])


__all__ = ["LostWorker", "RolloutWorkerError", "ShardedRolloutWorker", "WorkerLostWarning"]
