"""Rollout collection in local worker processes: :class:`ProcessRolloutWorker`."""

from __future__ import annotations

import multiprocessing
import os
import pickle
import signal
import time
import traceback
import warnings
import weakref
from multiprocessing.connection import Connection, wait
from typing import Any

import numpy as np

from fbl_drake.learning.problem import CONTROLLERS, LinearizationProblem
from fbl_drake.learning.rollout_batch import RolloutBatch, merge_shards
from fbl_drake.learning.rollout_requests import RolloutRequests
from fbl_drake.learning.rollout_worker import RolloutWorker

#: Start methods of worker processes. Never ``fork``: once the parent has run a backward
#: pass, a forked child that runs torch hangs for ever (docs/architecture.md, "Processes").
START_METHODS = ("forkserver", "spawn")

#: What the fork server imports once, before it forks any worker process: the modules a
#: problem unpickles into (torch, pydrake, the plants). The server is a fresh interpreter
#: that never runs torch, so forking it is safe, and each worker then starts in well under
#: a second instead of importing everything itself (seconds per process).
FORKSERVER_PRELOAD = ["fbl_drake.learning.process_worker", "fbl_drake.plants"]


class RolloutWorkerError(RuntimeError):
    """A worker process could not start, or every worker process is lost."""


class WorkerLostWarning(RuntimeWarning):
    """A worker process died or stopped answering; its rollouts ran on the others."""


class RemoteTraceback(Exception):
    """The traceback of an error raised in a worker process (the ``__cause__`` of the
    error re-raised in the parent)."""

    def __init__(self, text: str):
        super().__init__(text)
        self.text = text

    def __str__(self) -> str:
        return f'\n"""\n{self.text}"""'


def split_contiguous(num_rollouts: int, num_shards: int) -> list[slice]:
    """``num_shards`` consecutive slices of ``range(num_rollouts)``, sizes differing by at
    most one, larger first (as ``numpy.array_split``); no empty slice unless
    ``num_rollouts`` is 0 (then one)."""
    if num_shards < 1:
        raise ValueError(f"num_shards must be >= 1, got {num_shards}")
    count = max(1, min(num_shards, num_rollouts))
    size, extra = divmod(num_rollouts, count)
    bounds = np.cumsum([0] + [size + (i < extra) for i in range(count)])
    return [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


class ProcessRolloutWorker(RolloutWorker):
    """Runs a batch's rollouts in ``num_workers`` local processes, one contiguous shard
    each, and merges the shards into the batch a :class:`SerialRolloutWorker` gives.

    Each process is started once (``forkserver`` or ``spawn``, never ``fork``), unpickles
    the problem, builds its own serial worker with ``problem.make_worker(controller,
    **worker_options)`` (pydrake objects do not pickle; the problem does) and then serves
    calls: it receives theta and its shard of the requests, returns the shard's arrays.
    Randomness is all in the requests, so the merged batch is bit for bit the serial one,
    whatever the number of processes.

    Failures:

    - an error raised in a process (a bad theta, say) is raised again here, its type kept
      and the process's traceback as its ``__cause__``; the processes stay usable;
    - a process that dies (or, with ``call_timeout_s``, stops answering) is reported with
      a :class:`WorkerLostWarning` naming it and its exit code, and its shard is run again
      on the remaining processes; when none remains :class:`RolloutWorkerError` is raised.
      Completed shards are kept either way;
    - any other exception during a call (``KeyboardInterrupt``) terminates every process
      before it propagates.

    Processes ignore SIGINT (Ctrl-C reaches the parent, which stops them), exit when the
    parent's end of their pipe closes (the parent died), and are terminated by
    :meth:`close`, by leaving the ``with`` block, when the worker is garbage-collected and
    at interpreter exit: none is left behind.

    Args:
        problem: the learning problem (pickled once, sent to every process).
        num_workers: the number of processes (>= 1).
        controller: ``learned``, ``nominal`` or ``ideal``: whose training diagram runs.
        start_method: ``forkserver`` (default: forked from a fresh server process that
            has imported :data:`FORKSERVER_PRELOAD` once per parent process) or ``spawn``
            (each process a fresh interpreter that imports everything itself).
        startup_timeout_s: how long the processes may take to import and build their
            diagrams (the quadrotor re-derives its linearization, about 1 s).
        call_timeout_s: a process that has not answered a call within this many seconds is
            terminated and counted as lost (None: wait for ever).
        **worker_options: keyword arguments of :class:`SerialRolloutWorker` for the
            processes' workers (``state_bound``, ``divergence_penalty``, ...).

    Raises:
        ValueError: for a bad ``num_workers``, ``controller`` or ``start_method``.
        RolloutWorkerError: if a process fails to start (with its error) or does not
            report ready within ``startup_timeout_s``.
    """

    def __init__(
        self,
        problem: LinearizationProblem,
        num_workers: int = 2,
        controller: str = "learned",
        start_method: str = "forkserver",
        startup_timeout_s: float = 300.0,
        call_timeout_s: float | None = None,
        **worker_options: Any,
    ):
        if isinstance(num_workers, bool) or not isinstance(num_workers, int) or num_workers < 1:
            raise ValueError(f"num_workers must be an integer >= 1, got {num_workers!r}")
        if controller not in CONTROLLERS:
            raise ValueError(f"unknown controller {controller!r}; expected one of {CONTROLLERS}")
        if start_method not in START_METHODS:
            raise ValueError(
                f"start_method {start_method!r} not allowed; expected one of {START_METHODS} "
                "(never fork: a forked child of a process that has run torch can hang)"
            )
        if call_timeout_s is not None and not call_timeout_s > 0:
            raise ValueError(f"call_timeout_s must be > 0 or None, got {call_timeout_s!r}")
        self.controller = controller
        self.divergence_penalty = float(
            worker_options.get("divergence_penalty", problem.divergence_penalty)
        )
        self.call_timeout_s = call_timeout_s
        self.num_divergences = 0
        #: Messages of the processes lost so far (died or timed out), oldest first.
        self.lost: list[str] = []
        self._closed = False
        self._processes: list[multiprocessing.process.BaseProcess] = []
        self._connections: list[Connection] = []
        self._alive: list[bool] = []
        # Stops the processes even if close() is never called (garbage collection, exit).
        self._finalizer = weakref.finalize(
            self, _stop_processes, self._processes, self._connections, False
        )
        payload = pickle.dumps(problem)  # fails here, in the caller, if it does not pickle
        context = multiprocessing.get_context(start_method)
        if start_method == "forkserver":
            # Only read when the server starts (the first forkserver process of this parent).
            context.set_forkserver_preload(FORKSERVER_PRELOAD)
        try:
            for index in range(num_workers):
                parent_end, child_end = context.Pipe(duplex=True)
                process = context.Process(
                    target=_serve,
                    args=(child_end, payload, controller, worker_options),
                    name=f"fbl-rollout-worker-{index}",
                    daemon=True,
                )
                process.start()
                child_end.close()  # so that the child's death reads as EOF here
                self._processes.append(process)
                self._connections.append(parent_end)
                self._alive.append(True)
            self._await_ready(startup_timeout_s)
        except BaseException:
            self._terminate()
            raise

    # Public ----------------------------------------------------------------------------
    @property
    def num_workers(self) -> int:
        """Processes alive and serving."""
        return sum(self._alive)

    @property
    def pids(self) -> list[int]:
        """The process ids of every process started (alive or not)."""
        return [p.pid for p in self._processes if p.pid is not None]

    def collect(self, theta: np.ndarray | None, requests: RolloutRequests) -> RolloutBatch:
        if self._closed:
            raise RolloutWorkerError("this ProcessRolloutWorker is closed")
        try:
            shards = self._run_shards(theta, requests)
        except _RemoteError as remote:
            raise remote.error from RemoteTraceback(remote.text)
        except BaseException:
            # Interrupted mid-call (Ctrl-C) or every process lost: answers may be in
            # flight, so the pool cannot be reused. Stop every process, then propagate.
            self._terminate()
            raise
        shards.sort(key=lambda item: item[0])
        batch = merge_shards([shard for _, shard in shards], self.divergence_penalty)
        self.num_divergences += int(batch.diverged.sum())
        return batch

    def close(self) -> None:
        """Ask every process to exit, wait for it (terminate it if it does not); safe to
        call twice."""
        if not self._closed:
            self._closed = True
            self._finalizer.detach()
            _stop_processes(self._processes, self._connections, True)
            self._alive = [False] * len(self._alive)

    def __getstate__(self):
        raise TypeError(
            "a ProcessRolloutWorker holds processes and does not pickle; send the "
            "LinearizationProblem and build a worker where it is needed"
        )

    # Private ---------------------------------------------------------------------------
    def _terminate(self) -> None:
        if not self._closed:
            self._closed = True
            self._finalizer.detach()
            _stop_processes(self._processes, self._connections, False)
            self._alive = [False] * len(self._alive)

    def _await_ready(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        waiting = dict(enumerate(self._connections))
        while waiting:
            ready = wait(list(waiting.values()), timeout=max(0.0, deadline - time.monotonic()))
            if not ready:
                raise RolloutWorkerError(
                    f"rollout worker processes {sorted(waiting)} did not start within "
                    f"{timeout_s} s (startup_timeout_s)"
                )
            for connection in ready:
                index = self._connections.index(connection)
                del waiting[index]
                try:
                    reply = connection.recv()
                except (EOFError, OSError):
                    process = self._processes[index]
                    process.join(5.0)
                    raise RolloutWorkerError(
                        f"rollout worker process {index} (pid {process.pid}) died while "
                        f"starting, exit code {process.exitcode}"
                    ) from None
                if reply[0] != "ready":
                    _, error, text = reply
                    raise RolloutWorkerError(
                        f"rollout worker process {index} could not build its worker: "
                        f"{type(error).__name__}: {error}"
                    ) from RemoteTraceback(text)

    def _run_shards(
        self, theta: np.ndarray | None, requests: RolloutRequests
    ) -> list[tuple[int, RolloutBatch]]:
        """(first rollout index, shard batch) of every shard, after retries. The first
        pass splits the requests into one contiguous shard per process; the shard of a
        process lost on the way is split again over the processes left."""
        done: list[tuple[int, RolloutBatch]] = []
        pending = [slice(0, requests.num_rollouts)]
        while pending:
            live = self._live()
            if not live:
                raise RolloutWorkerError(
                    "every rollout worker process is lost; the last: " + self.lost[-1]
                )
            queue = [
                slice(whole.start + part.start, whole.start + part.stop)
                for whole in pending
                for part in split_contiguous(whole.stop - whole.start, len(live))
            ]
            pending = []
            jobs: dict[int, slice] = {}
            while queue or jobs:
                for index in self._live():
                    if queue and index not in jobs:
                        part = queue.pop(0)
                        if self._send(index, theta, requests, part):
                            jobs[index] = part
                        else:
                            pending.append(part)
                if not jobs:  # no process left to send to: the outer loop decides
                    pending.extend(queue)
                    break
                self._receive(jobs, done, pending)
        return done

    def _live(self) -> list[int]:
        return [i for i, alive in enumerate(self._alive) if alive]

    def _send(
        self, index: int, theta: np.ndarray | None, requests: RolloutRequests, part: slice
    ) -> bool:
        shard = RolloutRequests(requests.x0[part], requests.v[part], requests.w[part])
        try:
            self._connections[index].send(("collect", theta, shard))
        except (BrokenPipeError, EOFError, OSError):
            self._lose(index, "its pipe is closed")
            return False
        return True

    def _receive(
        self,
        jobs: dict[int, slice],
        done: list[tuple[int, RolloutBatch]],
        pending: list[slice],
    ) -> None:
        """Wait for at least one answer of the running ``jobs`` and file every answer."""
        by_connection = {self._connections[i]: i for i in jobs}
        ready = wait(list(by_connection), timeout=self.call_timeout_s)
        if not ready:
            for index in list(jobs):
                self._lose(index, f"it did not answer within {self.call_timeout_s} s")
                pending.append(jobs.pop(index))
            return
        remote_error = None
        for connection in ready:
            index = by_connection[connection]
            part = jobs.pop(index)
            try:
                reply = connection.recv()
            except (EOFError, OSError):
                self._lose(index, "it died")
                pending.append(part)
                continue
            if reply[0] == "ok":
                done.append((part.start, reply[1]))
            else:
                _, error, text = reply
                error.add_note(
                    f"raised in rollout worker process {index} (pid {self._processes[index].pid})"
                )
                remote_error = remote_error or _RemoteError(error, text)
        if remote_error is not None:
            # Drain the other answers so that the processes can serve the next call.
            while jobs:
                self._receive(jobs, done, pending)
            raise remote_error

    def _lose(self, index: int, reason: str) -> None:
        process = self._processes[index]
        self._alive[index] = False
        if process.is_alive():
            process.kill()
        process.join(5.0)
        self._connections[index].close()
        message = (
            f"rollout worker process {index} (pid {process.pid}) is lost: {reason} "
            f"(exit code {process.exitcode})"
        )
        self.lost.append(message)
        remaining = self.num_workers
        warnings.warn(
            f"{message}; its rollouts run again on the {remaining} remaining processes"
            if remaining
            else f"{message}; no process remains",
            WorkerLostWarning,
            stacklevel=4,
        )


class _RemoteError(Exception):
    def __init__(self, error: BaseException, text: str):
        super().__init__(str(error))
        self.error, self.text = error, text


def _stop_processes(
    processes: list[multiprocessing.process.BaseProcess],
    connections: list[Connection],
    graceful: bool,
) -> None:
    """Ask (``graceful``) or force every process to stop, then reap it: no process of the
    pool outlives this call."""
    if graceful:
        for connection in connections:
            try:
                connection.send(("close",))
            except (BrokenPipeError, EOFError, OSError):
                pass
        deadline = time.monotonic() + 10.0
        for process in processes:
            process.join(max(0.0, deadline - time.monotonic()))
    for process in processes:
        if process.is_alive():
            process.terminate()
    for process in processes:
        process.join(5.0)
        if process.is_alive():
            process.kill()
            process.join()
    for connection in connections:
        connection.close()


def _portable(error: BaseException) -> BaseException:
    """``error`` if it pickles, else a RuntimeError holding its text."""
    try:
        pickle.loads(pickle.dumps(error))
        return error
    except Exception:
        return RuntimeError(f"{type(error).__name__}: {error}")


def _serve(
    connection: Connection, payload: bytes, controller: str, options: dict[str, Any]
) -> None:
    """The loop of one worker process: build the worker, then answer calls until told to
    close or until the parent's end of the pipe closes."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    try:
        worker = pickle.loads(payload).make_worker(controller, **options)
    except Exception as error:
        connection.send(("error", _portable(error), traceback.format_exc()))
        return
    connection.send(("ready", os.getpid()))
    while True:
        try:
            message = connection.recv()
        except (EOFError, OSError):  # the parent is gone
            return
        if message[0] == "close":
            return
        _, theta, requests = message
        try:
            reply: tuple = ("ok", worker.collect_shard(theta, requests))
        except Exception as error:
            reply = ("error", _portable(error), traceback.format_exc())
        try:
            connection.send(reply)
        except (BrokenPipeError, OSError):
            return


__all__ = [
    "FORKSERVER_PRELOAD",
    "START_METHODS",
    "ProcessRolloutWorker",
    "RemoteTraceback",
    "RolloutWorkerError",
    "WorkerLostWarning",
    "split_contiguous",
]
