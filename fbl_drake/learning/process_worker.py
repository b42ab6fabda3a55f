"""Rollout collection in local worker processes: :class:`ProcessRolloutWorker`."""

from __future__ import annotations

import multiprocessing
import os
import pickle
import signal
import time
import traceback
import weakref
from multiprocessing.connection import Connection, wait
from typing import Any

import numpy as np

from fbl_drake import checks
from fbl_drake.learning.problem import LinearizationProblem
from fbl_drake.learning.rollout_batch import RolloutBatch
from fbl_drake.learning.rollout_requests import RolloutRequests
from fbl_drake.learning.sharded_rollout_worker import (
    LostWorker,
    RolloutWorkerError,
    ShardedRolloutWorker,
)

#: Start methods of worker processes. Never ``fork``: once the parent has run a backward
#: pass, a forked child that runs torch hangs for ever (docs/architecture.md, "Processes").
START_METHODS = ("forkserver", "spawn")

#: What the fork server imports once, before it forks any worker process: the modules a
#: problem unpickles into (torch, pydrake, the plants). The server is a fresh interpreter
#: that never runs torch, so forking it is safe, and each worker then starts in well under
#: a second instead of importing everything itself (seconds per process).
FORKSERVER_PRELOAD = ["fbl_drake.learning.process_worker", "fbl_drake.plants"]


class RemoteTraceback(Exception):
    """The traceback of an error raised in a worker process (the ``__cause__`` of the
    error re-raised in the parent)."""

    def __init__(self, text: str):
        super().__init__(text)
        self.text = text

    def __str__(self) -> str:
        return f'\n"""\n{self.text}"""'


class ProcessRolloutWorker(ShardedRolloutWorker):
    """Runs a batch's rollouts in ``num_workers`` local processes, one contiguous shard
    each, and merges the shards into the batch a :class:`SerialRolloutWorker` gives (the
    sharding, retries and merge are :class:`ShardedRolloutWorker`'s).

    Each process is started once (``forkserver`` or ``spawn``, never ``fork``), unpickles
    the problem, builds its own serial worker with ``problem.make_worker(controller,
    **worker_options)`` (pydrake objects do not pickle; the problem does) and then serves
    calls over a pipe: it receives theta and its shard of the requests, returns the
    shard's arrays.

    Failures: an error raised in a process (a bad theta, say) is raised again here, its
    type kept, a note naming the process and the process's traceback as its
    ``__cause__`` (:class:`RemoteTraceback`); a lost process is named in the
    :class:`WorkerLostWarning` with its exit code. Processes ignore SIGINT (Ctrl-C
    reaches the parent, which stops them), exit when the parent's end of their pipe
    closes (the parent died), and are terminated by :meth:`close`, by leaving the
    ``with`` block, when the worker is garbage-collected and at interpreter exit: none is
    left behind.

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
        ValueError: for a bad ``num_workers``, ``controller``, ``start_method`` or
            ``call_timeout_s``.
        RolloutWorkerError: if a process fails to start (with its error) or does not
            report ready within ``startup_timeout_s``.
    """

    unit, noun, plural = "rollout worker process", "process", "processes"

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
        super().__init__(problem, num_workers, controller, call_timeout_s, worker_options)
        try:
            checks.one_of("start_method", start_method, START_METHODS)
        except ValueError as error:
            raise ValueError(
                f"{error} (never fork: a forked child of a process that has run torch can hang)"
            ) from None
        self._processes: list[multiprocessing.process.BaseProcess] = []
        self._connections: list[Connection] = []
        # Stops the processes even if close() is never called (garbage collection, exit).
        self._finalizer = weakref.finalize(
            self, _stop_processes, self._processes, self._connections, False
        )
        payload = pickle.dumps(problem)  # fails here, in the caller, if it does not pickle
        try:
            self._start(start_method, (payload, controller, worker_options))
            self._await_ready(startup_timeout_s)
        except BaseException:
            self._stop(graceful=False)
            raise

    @property
    def pids(self) -> list[int]:
        """The process ids of every process started (alive or not)."""
        return [p.pid for p in self._processes if p.pid is not None]

    # The backend ---------------------------------------------------------------------------
    def _submit(self, index: int, theta: np.ndarray | None, shard: RolloutRequests) -> None:
        try:
            self._connections[index].send(("collect", theta, shard))
        except (BrokenPipeError, EOFError, OSError):
            raise LostWorker("its pipe is closed") from None

    def _gather(
        self, indices: list[int], timeout_s: float | None
    ) -> list[tuple[int, RolloutBatch | BaseException]]:
        by_connection = {self._connections[i]: i for i in indices}
        answers: list[tuple[int, RolloutBatch | BaseException]] = []
        for connection in wait(list(by_connection), timeout=timeout_s):
            index = by_connection[connection]
            try:
                reply = connection.recv()
            except (EOFError, OSError):
                answers.append((index, LostWorker("it died")))
                continue
            if reply[0] == "ok":
                answers.append((index, reply[1]))
                continue
            _, error, text = reply
            error.add_note(
                f"raised in rollout worker process {index} (pid {self._processes[index].pid})"
            )
            error.__cause__ = RemoteTraceback(text)
            answers.append((index, error))
        return answers

    def _kill(self, index: int) -> None:
        process = self._processes[index]
        if process.is_alive():
            process.kill()
        process.join(5.0)
        self._connections[index].close()

    def _lost_message(self, index: int, reason: str) -> str:
        process = self._processes[index]
        return (
            f"rollout worker process {index} (pid {process.pid}) is lost: {reason} "
            f"(exit code {process.exitcode})"
        )

    def _shutdown(self, graceful: bool) -> None:
        self._finalizer.detach()
        _stop_processes(self._processes, self._connections, graceful)

    # Start-up ------------------------------------------------------------------------------
    def _start(self, start_method: str, arguments: tuple) -> None:
        """Start one process per worker, serving ``_serve(pipe, *arguments)``."""
        context = multiprocessing.get_context(start_method)
        if start_method == "forkserver":
            # Only read when the server starts (the first forkserver process of this parent).
            context.set_forkserver_preload(FORKSERVER_PRELOAD)
        for index in range(len(self._alive)):
            parent_end, child_end = context.Pipe(duplex=True)
            process = context.Process(
                target=_serve,
                args=(child_end, *arguments),
                name=f"fbl-rollout-worker-{index}",
                daemon=True,
            )
            process.start()
            child_end.close()  # so that the child's death reads as EOF here
            self._processes.append(process)
            self._connections.append(parent_end)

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
]
