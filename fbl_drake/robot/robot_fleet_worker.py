"""Several robots, one learner: each robot a shard of every batch, all of them feeding one
transition log and one fit."""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from pathlib import Path

import numpy as np

from fbl_drake.learning.problem import LinearizationProblem
from fbl_drake.learning.rollout_batch import RolloutBatch
from fbl_drake.learning.rollout_requests import RolloutRequests
from fbl_drake.learning.sharded_rollout_worker import LostWorker, ShardedRolloutWorker
from fbl_drake.robot.background_fit import BackgroundFit
from fbl_drake.robot.robot_config import RobotConfig
from fbl_drake.robot.robot_link import RobotLost, _stderr
from fbl_drake.robot.robot_rollout_worker import (
    RobotRolloutWorker,
    real_time_collection,
)
from fbl_drake.robot.transition_log import TransitionLog

__all__ = ["RobotFleetWorker"]

#: The figures :meth:`RobotFleetWorker.statistics` gives as the worst robot's (the
#: largest); the fit's are given once, every other figure is summed over the robots.
_WORST = ("latency_median_ms", "latency_p99_ms", "latency_max_ms", "return_to_x_s")


class RobotFleetWorker(ShardedRolloutWorker):
    """Rollouts on several robots at once, one :class:`RobotRolloutWorker` a robot (each on
    its bus of ``robot.lcm_urls``), as the shards of the sharded worker base: a batch's
    rollouts are split into one contiguous shard per robot, each robot's loop runs its
    shard in a thread of its own, and the shards are merged in order.

    All robots feed one :class:`TransitionLog` (in ``transitions_dir``) and, with
    ``ridge_grid``, one :class:`BackgroundFit`: every robot's valid transitions are
    relabelled into the same normal equations, a proposal is judged on the most recent
    transitions of any robot, and a proposal taken is the law of every robot from its
    next command on. The fit's learning is started and finished once a batch, here.

    A robot that falls silent (``robot.status_timeout_s``) is lost: a
    :class:`WorkerLostWarning`, and its shard runs again on the robots left (its
    transitions so far stay in the log and the fit). A robot that stops safely, or any
    other error, halts the other robots at their next rollout and is raised here. A
    coverage certificate (``robot.coverage_target``) stops every robot.

    Python's threads share one interpreter: each loop holds it for about a millisecond a
    command (the law, the safety filter, the relabelling), so a fleet keeps up while the
    robots' commands together need less than the loop's thread can give (docs/robot.md
    measures two stand-ins).

    Args:
        problem: the learning problem.
        config: the robots (``robot.lcm_urls``, two or more) and what they share.
        transitions_dir: where transitions are appended (None: not logged).
        seed: the seed of the motions (robot i's targets are drawn from ``[seed, 19, i]``).
        log: where messages go; each robot's are prefixed with ``robot i:``.
        ridge_grid: the least-squares learner's relative ridge weights (see
            :class:`RobotRolloutWorker`): one fit for every robot.
    """

    unit, noun, plural = "robot", "robot", "robots"

    def __init__(
        self,
        problem: LinearizationProblem,
        config: RobotConfig,
        transitions_dir: str | os.PathLike | None = None,
        seed: int = 0,
        log: Callable[[str], None] = _stderr,
        ridge_grid: np.ndarray | None = None,
    ):
        config = config.validate()
        urls = config.urls
        super().__init__(problem, len(urls), "learned", None, {})
        self.config, self._log = config, log
        self.fit = BackgroundFit.of(problem, config, ridge_grid, seed)
        self._transitions = None
        if transitions_dir is not None:
            self._transitions = TransitionLog.of(Path(transitions_dir), problem)
        self.robots = [
            RobotRolloutWorker(
                problem,
                config.for_robot(i),
                transitions_dir,
                seed=seed,
                log=_prefixed(log, f"robot {i} ({url})"),
                fit=self.fit,
                transition_log=self._transitions,
                index=i,
            )  # fmt: skip
            for i, url in enumerate(urls)
        ]
        self._pool = ThreadPoolExecutor(len(urls), "fbl-robot")
        self._jobs: dict[int, Future] = {}

    # What the learner and the main job read ------------------------------------------------
    @property
    def coverage_certified(self) -> str | None:
        """Why collection stopped on ``robot.coverage_target`` (None: it has not)."""
        return None if self.fit is None else self.fit.certified

    @property
    def on_update(self) -> Callable[[dict[str, float]], None] | None:
        """Called with the newest coverage's figures after each proposal (in the thread
        of the robot whose loop noted it)."""
        return self.robots[0].on_update

    @on_update.setter
    def on_update(self, callback: Callable[[dict[str, float]], None] | None) -> None:
        for robot in self.robots:
            robot.on_update = callback

    def statistics(self) -> dict[str, float]:
        """Every robot's counts summed (``robots``: how many are alive), its latencies and
        return times the worst of the robots', the fit's figures once; and each robot's
        own ``commands``, ``missed_commands`` and ``latency_p99_ms`` as
        ``robot<i>_<name>``."""
        per_robot = [robot.statistics() for robot in self.robots]
        total: dict[str, float] = {"robots": self.num_workers}
        for name in dict.fromkeys(k for stats in per_robot for k in stats):
            values = [stats[name] for stats in per_robot if name in stats]
            if name.startswith("online_"):  # the shared fit's, the same in every robot
                total[name] = values[0]
            elif name in _WORST:
                total[name] = float(np.nanmax(values)) if np.isfinite(values).any() else np.nan
            else:
                total[name] = sum(values)
        for i, stats in enumerate(per_robot):
            for name in ("commands", "missed_commands", "latency_p99_ms"):
                if name in stats:
                    total[f"robot{i}_{name}"] = stats[name]
        return total

    # Collection ----------------------------------------------------------------------------
    def collect(self, theta: np.ndarray | None, requests: RolloutRequests) -> RolloutBatch:
        """The batch, each robot collecting its shard, with the process set for real-time
        loops meanwhile; the shared fit's learning started before and finished after."""
        for index in self._live():
            self.robots[index].halt = None
            _ = self.robots[index].link  # opened here, in order: each names its LCM log
        with real_time_collection():
            if self.fit is not None:
                self.robots[0].start_online(theta)
            batch = super().collect(theta, requests)
            self.robots[0].finish_online()
        return batch

    def _submit(self, index: int, theta: np.ndarray | None, shard: RolloutRequests) -> None:
        self._jobs[index] = self._pool.submit(self.robots[index].collect_shard, theta, shard)

    def _gather(
        self, indices: list[int], timeout_s: float | None
    ) -> list[tuple[int, RolloutBatch | BaseException]]:
        done, _ = wait([self._jobs[i] for i in indices], timeout_s, FIRST_COMPLETED)
        answers = []
        for index in indices:
            job = self._jobs[index]
            if job not in done:
                continue
            del self._jobs[index]
            error = job.exception()
            if isinstance(error, RobotLost):
                answers.append((index, LostWorker(str(error))))
            elif error is not None:
                self._halt(f"robot {index} stopped: {error}")
                answers.append((index, error))
            else:
                answers.append((index, job.result()))
        return answers

    def _halt(self, reason: str) -> None:
        for robot in self.robots:
            robot.halt = robot.halt or reason

    def _kill(self, index: int) -> None:
        self.robots[index].close()

    def _shutdown(self, graceful: bool) -> None:
        self._halt("the learner stopped")
        self._pool.shutdown(wait=True, cancel_futures=True)
        for robot in self.robots:
            robot.close()
        if self.fit is not None:
            self.fit.close()
        if self._transitions is not None:
            self._transitions.close()


def _prefixed(log: Callable[[str], None], name: str) -> Callable[[str], None]:
    return lambda message: log(f"{name}: {message}")
