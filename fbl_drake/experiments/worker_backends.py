"""The registry of rollout backends, :data:`WORKER_BACKENDS`: where a training run's
rollouts run (``workers.backend``), read by the config's validation, the command line's
``--backend`` and the main job.

The simulating backends are built by the learning layer's :func:`make_rollout_worker`
(which builds them for any controller, not only the learned one); the robot
(``fbl_drake.robot``, a layer above it) is the fourth.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from fbl_drake import checks
from fbl_drake.learning.least_squares import LeastSquaresConfig
from fbl_drake.learning.make_rollout_worker import make_rollout_worker
from fbl_drake.learning.problem import LinearizationProblem
from fbl_drake.learning.recursive_least_squares import ridge_grid
from fbl_drake.learning.rollout_worker import RolloutWorker
from fbl_drake.robot.robot_fleet_worker import RobotFleetWorker
from fbl_drake.robot.robot_rollout_worker import RobotRolloutWorker

if TYPE_CHECKING:
    from fbl_drake.experiments.config_schema import ExperimentConfig

__all__ = [
    "TRANSITIONS_FOLDER",
    "WORKER_BACKENDS",
    "WorkerBackend",
    "build_worker",
]

#: The folder of a robot run's transitions (fbl_drake.robot.transition_log).
TRANSITIONS_FOLDER = "transitions"
#: Builds a backend's training worker: ``build(config, problem, run_dir)`` (``run_dir``:
#: the run folder, None outside a run).
WorkerBuilder = Callable[["ExperimentConfig", LinearizationProblem, "Path | None"], RolloutWorker]


@dataclass(frozen=True)
class WorkerBackend:
    """One rollout backend of :data:`WORKER_BACKENDS`.

    Attributes:
        build: its training worker of a config (:data:`WorkerBuilder`).
        simulated: its rollouts are simulations, so a held-out set and tracking in
            simulation follow training; False for a robot, whose run reports its batch
            losses and its own figures (``fbl_drake control RUN`` tracks on it).
        one_worker: why it runs exactly one worker, for the message of a config asking
            for more (empty: any number).
        systems: the plant families it can drive (empty: any).
        systems_reason: why it drives those alone, for the message of another family.
    """

    build: WorkerBuilder
    simulated: bool = True
    one_worker: str = ""
    systems: tuple[str, ...] = ()
    systems_reason: str = ""


def _simulated(backend: str) -> WorkerBuilder:
    """The builder of one of the learning layer's simulating backends."""

    def build(
        config: ExperimentConfig, problem: LinearizationProblem, run_dir: Path | None
    ) -> RolloutWorker:
        w = config.workers
        try:
            return make_rollout_worker(
                problem, backend, w.num_workers, "learned", ray_address=w.ray_address
            )
        except ImportError as error:
            if backend != "ray":
                raise
            raise checks.ConfigError(
                f"workers.backend=ray needs Ray, which does not import here ({error}); "
                "pip install 'fbl-drake[ray]', or choose --backend process"
            ) from error

    return build


def _robot(
    config: ExperimentConfig, problem: LinearizationProblem, run_dir: Path | None
) -> RolloutWorker:
    """A robot over LCM (``robot.*``), its transitions logged to ``run_dir/transitions``;
    with the least-squares learner, the law changes while the arm moves (its ridge grid).
    Several robots (``robot.lcm_urls``) feed one log and one fit (:class:`RobotFleetWorker`)."""
    folder = None if run_dir is None else Path(run_dir) / TRANSITIONS_FOLDER
    learner = config.learner
    grid = None  # the law changes while the arm moves for least squares alone
    if isinstance(learner, LeastSquaresConfig):
        grid = ridge_grid(learner.ridge_min, learner.ridge_max, learner.ridge_count)
    if config.robot.lcm_urls:
        return RobotFleetWorker(problem, config.robot, folder, seed=config.seed, ridge_grid=grid)
    return RobotRolloutWorker(problem, config.robot, folder, seed=config.seed, ridge_grid=grid)


#: Every rollout backend by name: ``serial`` (one Simulator in the main process),
#: ``process`` (local worker processes), ``ray`` (Ray actors, the ``ray`` extra) and
#: ``robot`` (docs/robot.md).
WORKER_BACKENDS: dict[str, WorkerBackend] = {
    "serial": WorkerBackend(
        _simulated("serial"),
        one_worker="runs one worker (more need workers.backend=process or ray)",
    ),
    "process": WorkerBackend(_simulated("process")),
    "ray": WorkerBackend(_simulated("ray")),
    "robot": WorkerBackend(
        _robot,
        simulated=False,
        one_worker="drives one robot on each bus (robot.lcm_urls for several)",
        systems=("arm",),
        systems_reason=(
            "speaks Drake's iiwa protocol for seven-joint arms (another robot is one "
            "RobotAdapter subclass, docs/robot.md)"
        ),
    ),
}


def build_worker(
    config: ExperimentConfig, problem: LinearizationProblem, run_dir: str | Path | None = None
) -> RolloutWorker:
    """The training rollout worker of ``config.workers`` (serial, processes, Ray actors, or
    a robot over LCM whose transitions go to ``run_dir/transitions``); close it when done
    (it is a context manager).

    Raises:
        ConfigError: for the ``ray`` backend when Ray cannot be imported.
    """
    run_dir = None if run_dir is None else Path(run_dir)
    return WORKER_BACKENDS[config.workers.backend].build(config, problem, run_dir)
