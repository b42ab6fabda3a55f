"""Rollout collection on Ray actors, local or on a cluster: :class:`RayRolloutWorker`
(the ``ray`` extra: ``pip install 'fbl-drake[ray]'``)."""

from __future__ import annotations

import contextlib
import logging
import os
import pickle
import socket
from collections.abc import Iterator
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

try:
    import ray
    from ray import exceptions as ray_exceptions
except ImportError as error:  # pragma: no cover - depends on the installed extras
    raise ImportError("the ray backend needs Ray: pip install 'fbl-drake[ray]'") from error


class RolloutActor:
    """The code of one Ray actor: a serial worker built once from the pickled problem."""

    def __init__(self, payload: bytes, controller: str, options: dict[str, Any]):
        self._worker = pickle.loads(payload).make_worker(controller, **options)

    def ready(self) -> int:
        return os.getpid()

    def collect_shard(self, theta: np.ndarray | None, requests: RolloutRequests) -> RolloutBatch:
        return self._worker.collect_shard(theta, requests)


class RayRolloutWorker(ShardedRolloutWorker):
    """Runs a batch's rollouts on ``num_workers`` Ray actors, one contiguous shard each,
    and merges the shards into the batch a :class:`SerialRolloutWorker` gives (bit for
    bit: the actors run the same worker code as :class:`ProcessRolloutWorker`'s processes;
    the sharding, retries and merge are :class:`ShardedRolloutWorker`'s).

    Ray is used as found: if it is already initialised (``ray.init`` by the caller, or a
    Ray job on a cluster) the actors go there; otherwise this worker connects to
    ``address`` (an existing cluster, e.g. ``auto`` or ``ray://head:10001``; None: the
    ``RAY_ADDRESS`` environment variable's, as ``ray.init``) or, when neither gives one,
    starts a local Ray instance, and shuts down what it started on :meth:`close` (a Ray
    instance it starts runs its workers at nice 0, not Ray's default 15, unless
    ``RAY_worker_niceness`` says otherwise). On a cluster, fbl-drake (with its
    dependencies) must be installed on every node, or given through Ray's
    ``runtime_env``.

    Failures, as for processes: an error raised in an actor is raised again here (Ray's
    ``RayTaskError`` is an instance of the original type, whose traceback it carries); an
    actor that dies is reported with a :class:`WorkerLostWarning` and its shard rerun on
    the actors left; with none left :class:`RolloutWorkerError` is raised.

    Args:
        problem: the learning problem (pickled once, put in Ray's object store).
        num_workers: the number of actors (>= 1).
        controller: ``learned``, ``nominal`` or ``ideal``.
        address: an existing cluster's address; None: use the running Ray, else the
            cluster of the ``RAY_ADDRESS`` environment variable (as ``ray.init``), else
            start a local instance.
        num_cpus_per_worker: CPUs Ray reserves per actor.
        startup_timeout_s: how long the actors may take to start and build their workers.
        connect_timeout_s: how long the cluster at ``address`` may take to accept a
            connection (a TCP connection to its port, before ``ray.init``); ``ray.init``
            itself then makes one attempt (about 40 s at most where nothing answers as Ray),
            not Ray's twenty.
        call_timeout_s: an actor that has not answered a call within this many seconds is
            killed and counted as lost (None: wait for ever).
        ray_init_options: more keyword arguments of ``ray.init`` when this worker calls it.
        **worker_options: keyword arguments of ``SerialRolloutWorker`` for the actors.

    Raises:
        ConfigError: for a bad ``num_workers``, ``controller`` or ``call_timeout_s``, or
            an ``address`` where no Ray cluster answers.
        RolloutWorkerError: if an actor fails to build its worker or the actors do not
            start within ``startup_timeout_s``.
    """

    unit, noun, plural = "Ray actor", "actor", "actors"

    def __init__(
        self,
        problem: LinearizationProblem,
        num_workers: int = 2,
        controller: str = "learned",
        address: str | None = None,
        num_cpus_per_worker: float = 1.0,
        startup_timeout_s: float = 300.0,
        connect_timeout_s: float = 10.0,
        call_timeout_s: float | None = None,
        ray_init_options: dict[str, Any] | None = None,
        **worker_options: Any,
    ):
        super().__init__(problem, num_workers, controller, call_timeout_s, worker_options)
        self._actors: list[Any] = []
        self._calls: dict[int, Any] = {}  # the running call of each actor
        payload = pickle.dumps(problem)  # fails here if the problem does not pickle
        total_cpus = int(np.ceil(num_workers * num_cpus_per_worker))
        connect_timeout_s = checks.positive("connect_timeout_s", connect_timeout_s, "s")
        self._owns_ray = _init_ray(address, total_cpus, ray_init_options or {}, connect_timeout_s)
        actor_class = ray.remote(num_cpus=num_cpus_per_worker)(RolloutActor)
        self._actors = [
            actor_class.remote(payload, controller, worker_options) for _ in range(num_workers)
        ]
        self.pids = self._await_ready(startup_timeout_s)

    def kill_actor(self, index: int) -> None:
        """Kill actor ``index`` as a crash would (for tests of lost actors)."""
        ray.kill(self._actors[index], no_restart=True)

    # The backend ---------------------------------------------------------------------------
    def _submit(self, index: int, theta: np.ndarray | None, shard: RolloutRequests) -> None:
        self._calls[index] = self._actors[index].collect_shard.remote(theta, shard)

    def _gather(
        self, indices: list[int], timeout_s: float | None
    ) -> list[tuple[int, RolloutBatch | BaseException]]:
        by_call = {self._calls[i]: i for i in indices}
        ready, _ = ray.wait(list(by_call), num_returns=1, timeout=timeout_s)
        answers: list[tuple[int, RolloutBatch | BaseException]] = []
        for call in ready:
            index = by_call[call]
            del self._calls[index]
            try:
                answers.append((index, ray.get(call)))
            except ray_exceptions.RayTaskError as error:
                answers.append((index, error))
            except ray_exceptions.RayActorError as error:
                answers.append((index, LostWorker(f"it died ({type(error).__name__})")))
        return answers

    def _kill(self, index: int) -> None:
        self._calls.pop(index, None)
        try:
            ray.kill(self._actors[index], no_restart=True)
        except Exception:  # already gone
            pass

    def _shutdown(self, graceful: bool) -> None:
        """Kill the actors and shut down the Ray instance this worker started."""
        for index, alive in enumerate(self._alive):
            if alive:
                self._kill(index)
        if self._owns_ray and ray.is_initialized():
            ray.shutdown()

    def _await_ready(self, timeout_s: float) -> list[int]:
        """The actors' process ids, once each has built its worker."""
        try:
            return ray.get([a.ready.remote() for a in self._actors], timeout=timeout_s)
        except ray_exceptions.GetTimeoutError:
            self.close()
            raise RolloutWorkerError(
                f"Ray actors did not start within {timeout_s} s (startup_timeout_s); "
                "does the cluster have the CPUs for them?"
            ) from None
        except ray_exceptions.RayError as error:
            self.close()
            raise RolloutWorkerError(f"a Ray actor could not build its worker: {error}") from error


def _init_ray(
    address: str | None, total_cpus: int, init_options: dict[str, Any], connect_timeout_s: float
) -> bool:
    """Start or join Ray unless it is initialised; whether this call started it.

    Args:
        address: a cluster's address; None: the ``RAY_ADDRESS`` environment variable's,
            else a new local instance.
        total_cpus: the CPUs the actors reserve (a local instance gets at least these).
        init_options: more keyword arguments of ``ray.init``.
        connect_timeout_s: how long a cluster's port may take to accept a connection.

    Raises:
        ConfigError: if no Ray cluster answers at ``address``.
    """
    if ray.is_initialized():
        return False
    options: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # offline machines
    # Ray runs its workers at nice 15 by default, behind everything else on a shared
    # machine; here the actors are the work.
    os.environ.setdefault("RAY_worker_niceness", "0")
    # As ray.init: no address given, the RAY_ADDRESS environment variable's.
    address = address or os.environ.get("RAY_ADDRESS") or None
    if not address:
        # "local": a new instance even if `ray start` left an address behind in Ray's
        # temp folder (ray.init() would try to join that cluster).
        cpus = max(os.cpu_count() or 1, total_cpus)
        ray.init(**{**options, "address": "local", "num_cpus": cpus, **init_options})
        return True
    _check_reachable(address, connect_timeout_s)
    # Without Ray's "Connecting to existing Ray cluster" line: an error is then one line.
    options["logging_level"] = logging.WARNING
    try:
        with _one_connection_attempt():
            ray.init(**{**options, "address": address, **init_options})
    except ConnectionError as error:  # not as a Ray cluster, or refused (a token missing)
        raise checks.ConfigError(
            f"Ray could not connect to a cluster at {address} (workers.ray_address): {error}"
        ) from None
    return True


def _check_reachable(address: str, timeout_s: float) -> None:
    """Raise ConfigError unless the host and port of ``address`` (``host:port`` or
    ``ray://host:port``; others, such as ``auto``, are Ray's to resolve) accept a TCP
    connection within ``timeout_s``: where nothing listens, ``ray.init`` retries for
    minutes, printing Ray's warnings."""
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not (host and port.isdigit()):
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as error:
        reason = "timed out" if isinstance(error, TimeoutError) else error.strerror or error
        raise checks.ConfigError(
            f"no Ray cluster answers at {address} (workers.ray_address): a connection to "
            f"{host}:{port} failed within {timeout_s:g} s ({reason}); start the cluster "
            "(`ray start --head` on its head node) or correct the address"
        ) from None


@contextlib.contextmanager
def _one_connection_attempt() -> Iterator[None]:
    """Inside the block ``ray.init`` makes one attempt to reach a cluster's GCS instead of
    twenty (``RAY_gcs_server_port_wait_time_s``, read when it connects; unless set by the
    user): one attempt gives up after about 40 s."""
    name = "RAY_gcs_server_port_wait_time_s"
    if name in os.environ:
        yield
        return
    os.environ[name] = "1"
    try:
        yield
    finally:
        del os.environ[name]
