"""The one place a rollout worker is built from a backend name."""

from __future__ import annotations

from typing import Any

from fbl_drake import checks
from fbl_drake.learning.problem import LinearizationProblem
from fbl_drake.learning.rollout_worker import RolloutWorker

#: The simulating backends: serial: one reused Simulator in this process; process: local
#: worker processes; ray: Ray actors, on a local Ray instance or an existing cluster (the
#: ``ray`` extra). The experiment layer's ``WORKER_BACKENDS`` adds the robot.
BACKENDS = ("serial", "process", "ray")


def make_rollout_worker(
    problem: LinearizationProblem,
    backend: str = "serial",
    num_workers: int = 1,
    controller: str = "learned",
    ray_address: str = "",
    **worker_options: Any,
) -> RolloutWorker:
    """A rollout worker of ``controller``'s training diagram on ``backend``.

    Every backend returns the same batch for the same requests; close the worker (or use
    it as a context manager) to stop its processes or actors.

    Args:
        problem: the learning problem.
        backend: ``serial``, ``process`` or ``ray``.
        num_workers: processes (``process``) or actors (``ray``); 1 for ``serial``.
        controller: ``learned``, ``nominal`` or ``ideal``.
        ray_address: ``ray`` only: an existing cluster's address (``auto``,
            ``ray://host:10001``); empty starts a local Ray instance.
        **worker_options: keyword arguments of ``SerialRolloutWorker`` (``state_bound``, ...).

    Raises:
        ConfigError: for an unknown backend or a bad worker count.
        ImportError: for ``ray`` when Ray is not installed (``pip install 'fbl-drake[ray]'``).
    """
    checks.one_of("backend", backend, BACKENDS)
    checks.integer("num_workers", num_workers, 1)
    if ray_address and backend != "ray":
        raise checks.ConfigError(
            f"ray_address {ray_address!r} is for the ray backend, not {backend!r}"
        )
    if backend == "serial":
        if num_workers != 1:
            raise checks.ConfigError(
                f"the serial backend runs one worker, got num_workers={num_workers}; "
                "choose the process or ray backend for more"
            )
        return problem.make_worker(controller, **worker_options)
    if backend == "process":
        from fbl_drake.learning.process_worker import ProcessRolloutWorker

        return ProcessRolloutWorker(problem, num_workers, controller, **worker_options)
    from fbl_drake.learning.ray_worker import RayRolloutWorker

    return RayRolloutWorker(
        problem, num_workers, controller, address=ray_address or None, **worker_options
    )
