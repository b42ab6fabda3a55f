"""Rollout collection on Ray actors, local or on a cluster: :class:`RayRolloutWorker`
(the ``ray`` extra: ``pip install 'fbl-drake[ray]'``)."""

from __future__ import annotations

import os
import pickle
import warnings
from typing import Any

import numpy as np

from fbl_drake.learning.problem import CONTROLLERS, LinearizationProblem
from fbl_drake.learning.process_worker import (
    RolloutWorkerError,
    WorkerLostWarning,
    split_contiguous,
)
from fbl_drake.learning.rollout_batch import RolloutBatch, merge_shards
from fbl_drake.learning.rollout_requests import RolloutRequests
from fbl_drake.learning.rollout_worker import RolloutWorker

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


class RayRolloutWorker(RolloutWorker):
    """Runs a batch's rollouts on ``num_workers`` Ray actors, one contiguous shard each,
    and merges the shards into the batch a :class:`SerialRolloutWorker` gives (bit for
    bit: the actors run the same worker code as :class:`ProcessRolloutWorker`'s processes).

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
        call_timeout_s: an actor that has not answered a call within this many seconds is
            killed and counted as lost (None: wait for ever).
        ray_init_options: more keyword arguments of ``ray.init`` when this worker calls it.
        **worker_options: keyword arguments of ``SerialRolloutWorker`` for the actors.
    """

    def __init__(
        self,
        problem: LinearizationProblem,
        num_workers: int = 2,
        controller: str = "learned",
        address: str | None = None,
        num_cpus_per_worker: float = 1.0,
        startup_timeout_s: float = 300.0,
        call_timeout_s: float | None = None,
        ray_init_options: dict[str, Any] | None = None,
        **worker_options: Any,
    ):
        if isinstance(num_workers, bool) or not isinstance(num_workers, int) or num_workers < 1:
            raise ValueError(f"num_workers must be an integer >= 1, got {num_workers!r}")
        if controller not in CONTROLLERS:
            raise ValueError(f"unknown controller {controller!r}; expected one of {CONTROLLERS}")
        if call_timeout_s is not None and not call_timeout_s > 0:
            raise ValueError(f"call_timeout_s must be > 0 or None, got {call_timeout_s!r}")
        self.divergence_penalty = float(
            worker_options.get("divergence_penalty", problem.divergence_penalty)
        )
        self.call_timeout_s = call_timeout_s
        self.num_divergences = 0
        self.lost: list[str] = []
        self._closed = False
        self._owns_ray = False
        self._actors: list[Any] = []
        self._alive: list[bool] = []
        payload = pickle.dumps(problem)  # fails here if the problem does not pickle
        if not ray.is_initialized():
            options = {"include_dashboard": False, "log_to_driver": False}
            os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # offline machines
            # Ray runs its workers at nice 15 by default, behind everything else on a
            # shared machine; here the actors are the work.
            os.environ.setdefault("RAY_worker_niceness", "0")
            # As ray.init: no address given, the RAY_ADDRESS environment variable's.
            address = address or os.environ.get("RAY_ADDRESS") or None
            if address:
                options["address"] = address
            else:
                # "local": a new instance even if `ray start` left an address behind in
                # Ray's temp folder (ray.init() would try to join that cluster).
                options["address"] = "local"
                options["num_cpus"] = max(
                    os.cpu_count() or 1, int(np.ceil(num_workers * num_cpus_per_worker))
                )
            ray.init(**{**options, **(ray_init_options or {})})
            self._owns_ray = True
        actor_class = ray.remote(num_cpus=num_cpus_per_worker)(RolloutActor)
        self._actors = [
            actor_class.remote(payload, controller, worker_options) for _ in range(num_workers)
        ]
        self._alive = [True] * num_workers
        try:
            self.pids = ray.get([a.ready.remote() for a in self._actors], timeout=startup_timeout_s)
        except ray_exceptions.GetTimeoutError:
            self.close()
            raise RolloutWorkerError(
                f"Ray actors did not start within {startup_timeout_s} s (startup_timeout_s); "
                "does the cluster have the CPUs for them?"
            ) from None
        except ray_exceptions.RayError as error:
            self.close()
            raise RolloutWorkerError(f"a Ray actor could not build its worker: {error}") from error

    @property
    def num_workers(self) -> int:
        """Actors alive and serving."""
        return sum(self._alive)

    def collect(self, theta: np.ndarray | None, requests: RolloutRequests) -> RolloutBatch:
        if self._closed:
            raise RolloutWorkerError("this RayRolloutWorker is closed")
        done: list[tuple[int, RolloutBatch]] = []
        pending = [slice(0, requests.num_rollouts)]
        theta_ref = ray.put(theta)
        while pending:
            live = [i for i, alive in enumerate(self._alive) if alive]
            if not live:
                raise RolloutWorkerError("every Ray actor is lost; the last: " + self.lost[-1])
            parts = [
                slice(whole.start + part.start, whole.start + part.stop)
                for whole in pending
                for part in split_contiguous(whole.stop - whole.start, len(live))
            ]
            pending = []
            calls = []
            for n, part in enumerate(parts):
                index = live[n % len(live)]
                shard = RolloutRequests(requests.x0[part], requests.v[part], requests.w[part])
                calls.append(
                    (index, part, self._actors[index].collect_shard.remote(theta_ref, shard))
                )
            remote_error = None
            for index, part, ref in calls:
                try:
                    done.append((part.start, ray.get(ref, timeout=self.call_timeout_s)))
                except ray_exceptions.RayTaskError as error:
                    remote_error = remote_error or error
                except ray_exceptions.GetTimeoutError:
                    self._lose(index, f"it did not answer within {self.call_timeout_s} s")
                    pending.append(part)
                except ray_exceptions.RayActorError as error:
                    self._lose(index, f"it died ({type(error).__name__})")
                    pending.append(part)
            if remote_error is not None:
                raise remote_error
        done.sort(key=lambda item: item[0])
        batch = merge_shards([shard for _, shard in done], self.divergence_penalty)
        self.num_divergences += int(batch.diverged.sum())
        return batch

    def kill_actor(self, index: int) -> None:
        """Kill actor ``index`` as a crash would (for tests of lost actors)."""
        ray.kill(self._actors[index], no_restart=True)

    def close(self) -> None:
        """Kill the actors and shut down the Ray instance this worker started; safe to
        call twice."""
        if self._closed:
            return
        self._closed = True
        for actor, alive in zip(self._actors, self._alive, strict=True):
            if alive:
                try:
                    ray.kill(actor, no_restart=True)
                except Exception:  # already gone
                    pass
        self._alive = [False] * len(self._alive)
        if self._owns_ray and ray.is_initialized():
            ray.shutdown()

    def __getstate__(self):
        raise TypeError("a RayRolloutWorker holds actors and does not pickle")

    def _lose(self, index: int, reason: str) -> None:
        if not self._alive[index]:
            return
        self._alive[index] = False
        try:
            ray.kill(self._actors[index], no_restart=True)
        except Exception:
            pass
        message = f"Ray actor {index} is lost: {reason}"
        self.lost.append(message)
        remaining = self.num_workers
        warnings.warn(
            f"{message}; its rollouts run again on the {remaining} remaining actors"
            if remaining
            else f"{message}; no actor remains",
            WorkerLostWarning,
            stacklevel=3,
        )
