"""The one interface of learners: collect_rollouts(), update(batch), learn(epochs)."""

from __future__ import annotations

import abc
import contextlib
import math
import os
import time
from collections.abc import Callable, Iterator
from typing import Any, Protocol, Self

import numpy as np
import torch

from fbl_drake import checks
from fbl_drake.bases.linear_correction import LinearCorrection
from fbl_drake.learning.checkpoint import load_checkpoint, save_checkpoint
from fbl_drake.learning.divergence_stop import START_ADVICE, DivergenceStop, LearningDiverged
from fbl_drake.learning.problem import LinearizationProblem
from fbl_drake.learning.rollout_batch import RolloutBatch
from fbl_drake.learning.rollout_requests import RolloutRequests
from fbl_drake.learning.rollout_worker import RolloutWorker
from fbl_drake.plants.plant_factory import at_effort_limits

#: callback(learner, metrics) after each epoch; returning False stops learning.
Callback = Callable[["Learner", dict[str, float]], bool | None]


class LearnerSettings(Protocol):
    """A learner's settings: a dataclass that checks itself."""

    def validate(self, prefix: str = "learner") -> Self:
        """Raise ConfigError naming the first bad setting (``prefix``: the settings' key
        in the experiment config)."""


@contextlib.contextmanager
def torch_threads(count: int) -> Iterator[None]:
    """Run torch's intra-op work on ``count`` threads inside the block, then restore.

    The learners' updates are small: a second thread barely helps, and where the cores are
    busy (rollout workers, other jobs), or just after a collection, OpenMP's waiting threads
    made updates 5-20x slower on the 2-core machine (REINFORCE's epoch on the paper's RBFs:
    33 ms instead of 2 ms). One thread also makes the numbers independent of the machine's
    setting.
    """
    before = torch.get_num_threads()
    torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(before)


class Learner(abc.ABC):
    """Learns theta of the problem's correction from rollout batches.

    The base class owns construction (the settings checked, the worker, the generator, the
    starting theta), collection (:meth:`collect_rollouts`) and the loop (:meth:`learn`,
    with metrics, callbacks and atomic checkpoints); a subclass builds its own state in
    :meth:`_setup` (where it sets ``planned_epochs``), says how many rollouts an epoch has
    and how much exploration noise they get (:meth:`num_rollouts`, :meth:`noise_std`) and
    implements :meth:`update`. All randomness comes from one ``numpy.random.Generator``
    seeded by ``seed`` and saved in checkpoints, so a resumed run continues exactly as an
    uninterrupted one.

    Args:
        problem: the learning problem.
        config: the learner's settings (a dataclass with ``validate()``, called first).
        worker: the rollout worker (built from ``problem`` when None).
        seed: the seed of the learner's generator.
        divergence_stop: when :meth:`learn` gives up on a diverging run (default:
            :class:`DivergenceStop`'s defaults; ``DivergenceStop(enabled=False)`` never).

    Raises:
        ConfigError: if a setting is bad, or if the learner ``needs_linear_correction`` and
            the problem's parameterization is not a ``LinearCorrection``.
    """

    name: str = "learner"
    #: epochs ``learn()`` runs when not told otherwise (set by subclasses from their config).
    planned_epochs: int = 1
    #: True for learners whose update needs the design psi(x, v) of a correction linear in
    #: theta (a ``LinearCorrection``: rbf or polynomial basis); checked at construction.
    needs_linear_correction: bool = False

    def __init__(
        self,
        problem: LinearizationProblem,
        config: LearnerSettings,
        worker: RolloutWorker | None = None,
        seed: int = 0,
        divergence_stop: DivergenceStop | None = None,
    ):
        config.validate()
        self.divergence_stop = (divergence_stop or DivergenceStop()).validate()
        if self.needs_linear_correction and not isinstance(
            problem.parameterization, LinearCorrection
        ):
            raise checks.ConfigError(
                f"{self.name} needs a correction linear in theta (rbf or polynomial basis), got "
                f"{type(problem.parameterization).__name__}; choose such a basis, or a learner "
                "that takes any parameterization (reinforce, ppo)"
            )
        self.problem = problem
        self.worker = worker if worker is not None else problem.make_worker("learned")
        self.rng = np.random.default_rng(seed)
        self.theta = problem.parameterization.initial_parameters()
        self.epoch = 0
        self.history: list[dict[str, float]] = []
        #: theta and noise standard deviation of the last :meth:`collect_rollouts` (the
        #: behaviour policy of that batch, for learners that reuse it over several steps).
        self.behaviour_theta = self.theta.copy()
        self.behaviour_noise_std: float | np.ndarray = 0.0
        #: The batch of the last epoch ``learn`` ran (for callbacks that log data).
        self.last_batch: RolloutBatch | None = None
        self.config = config
        self._setup()

    def _setup(self) -> None:  # noqa: B027 (optional hook)
        """Build the learner's own state (optimisers, networks, data) once the base's exists
        (``self.config``, ``self.rng``, ``self.theta``), and set ``planned_epochs``."""

    @abc.abstractmethod
    def num_rollouts(self) -> int:
        """Rollouts of this epoch's batch."""

    @abc.abstractmethod
    def noise_std(self) -> float | np.ndarray:
        """Standard deviation of this epoch's exploration noise w_k (a scalar or one entry
        per input, input units)."""

    def antithetic_exploration(self) -> bool:
        """Whether batches come in mirrored pairs (:meth:`RolloutRequests.sample`)."""
        return False

    def collect_rollouts(self) -> RolloutBatch:
        """Collect this epoch's batch with the current controller.

        Draws x_0 ~ X, v_k ~ V (the ball of ``problem.virtual_input_radius``) and w_k ~ N(0, noise_std²) from the learner's generator (in
        that order), records the behaviour policy (``behaviour_theta``,
        ``behaviour_noise_std``) and runs the requests through the worker.
        """
        p = self.problem
        noise_std = self.noise_std()
        requests = RolloutRequests.sample(
            self.rng,
            p.state_box,
            self.num_rollouts(),
            p.num_steps,
            p.num_inputs,
            noise_std,
            p.virtual_input_radius,
            antithetic=self.antithetic_exploration(),
            num_outputs=p.num_outputs,
        )
        self.behaviour_theta = self.theta.copy()
        self.behaviour_noise_std = noise_std
        return self.worker.collect(self.theta, requests)

    def _steps_at_effort_limit(self, batch: RolloutBatch) -> int:
        """Scored steps whose applied input reached the plant's effort limits (0 if the
        plant has none)."""
        limits = self.problem.factory.effort_limits
        if limits is None:
            return 0
        return int(np.sum(at_effort_limits(batch.u, limits) & batch.scored))

    @abc.abstractmethod
    def update(self, batch: RolloutBatch) -> dict[str, float]:
        """Update theta from a batch; return metrics of the update."""

    def learn(
        self,
        epochs: int | None = None,
        callback: Callback | None = None,
        checkpoint_path: str | os.PathLike | None = None,
        checkpoint_every: int = 1,
    ) -> list[dict[str, float]]:
        """Run epochs until ``self.epoch == epochs`` (default: the planned number); returns
        the metrics history.

        A checkpoint is written atomically every ``checkpoint_every`` epochs and after the
        last one, so an interrupted run loses at most the epochs since the last checkpoint.
        """
        epochs = self.planned_epochs if epochs is None else int(epochs)
        checks.integer("checkpoint_every", checkpoint_every)
        while self.epoch < epochs:
            metrics = self._run_epoch()
            self.history.append(metrics)
            # The callback may add metrics to this epoch's row; the checkpoint then holds them.
            stop = callback is not None and callback(self, metrics) is False
            diverged = self.stop_reason()
            if checkpoint_path is not None and (
                self.epoch % checkpoint_every == 0 or self.epoch == epochs or stop or diverged
            ):
                self.save(checkpoint_path)
            if diverged:
                raise LearningDiverged(self._divergence_message(diverged, checkpoint_path))
            if stop:
                break
        return self.history

    def _run_epoch(self) -> dict[str, float]:
        """Collect one batch, update theta from it; the epoch's metrics."""
        start = time.perf_counter()
        batch = self.last_batch = self.collect_rollouts()
        collected = time.perf_counter()
        metrics = self.update(batch)
        done = time.perf_counter()
        if not np.all(np.isfinite(self.theta)):
            raise FloatingPointError(f"{self.name} produced non-finite theta at epoch {self.epoch}")
        self.epoch += 1
        losses = batch.loss[batch.valid]
        return {
            "epoch": self.epoch,
            "batch_loss": float(losses.mean()) if losses.size else math.inf,
            "rollouts": batch.num_rollouts,
            "transitions": batch.num_transitions,
            "diverged": int(batch.diverged.sum()),
            "regularized": int(batch.regularized.sum()),
            "at_effort_limit": self._steps_at_effort_limit(batch),
            "time_simulation_s": collected - start,
            "time_update_s": done - collected,
            **metrics,
        }

    def stop_reason(self) -> str | None:
        """Why the run should stop as diverging now (None: go on), after an epoch: the
        :class:`DivergenceStop`'s reason (learners may add their own)."""
        return self.divergence_stop.reason(self.history)

    def _divergence_message(self, reason: str, checkpoint_path) -> str:
        advice = (
            START_ADVICE
            if self.divergence_stop.diverged_from_start(self.history)
            else self.divergence_advice()
        )
        kept = (
            f"the checkpoint {checkpoint_path} keeps epoch {self.epoch}"
            if checkpoint_path is not None
            else "no checkpoint was asked for"
        )
        return (
            f"{self.name} stopped at epoch {self.epoch}: {reason}. {advice} "
            f"({kept}; `divergence_stop.enabled=false` lets a run go on regardless)"
        )

    def divergence_advice(self) -> str:
        """What to change when this learner diverges (learners name their own settings)."""
        return "Lower the learner's step size or its exploration noise, or choose another basis."

    # Checkpointing -------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Plain data (tensors, numbers, strings, lists, dicts) of the learner's state."""
        return {
            "learner": self.name,
            "epoch": self.epoch,
            "theta": torch.from_numpy(self.theta.copy()),
            "rng": self.rng.bit_generator.state,
            "history": list(self.history),
            "extra": self._extra_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state.get("learner") != self.name:
            raise checks.ConfigError(
                f"checkpoint is of learner {state.get('learner')!r}, not {self.name!r}"
            )
        theta = state["theta"].numpy().astype(float)
        self.theta = self.problem.parameterization.check_parameters(theta)
        self.epoch = int(state["epoch"])
        self.rng.bit_generator.state = state["rng"]
        self.history = list(state["history"])
        self._load_extra_state(state["extra"])

    def save(self, path: str | os.PathLike) -> None:
        save_checkpoint(path, self.state_dict())

    def load(self, path: str | os.PathLike) -> None:
        state = load_checkpoint(path)
        try:
            self.load_state_dict(state)
        except (KeyError, TypeError, AttributeError) as error:
            raise checks.ConfigError(
                f"checkpoint {path} is missing or has malformed fields: {error}"
            ) from error

    def _extra_state(self) -> dict[str, Any]:
        return {}

    def _load_extra_state(self, extra: dict[str, Any]) -> None:  # noqa: B027 (optional hook)
        """Restore what :meth:`_extra_state` saved; learners without extra state keep this."""
