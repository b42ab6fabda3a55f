"""REINFORCE with an average-reward baseline and per-step credit (the paper's learner)."""

from dataclasses import dataclass
from typing import Any, Protocol, Self

import numpy as np
import torch

from fbl_drake import checks
from fbl_drake.learning.learner import Learner, torch_threads
from fbl_drake.learning.rollout_batch import RolloutBatch

SIGMA_SCHEDULES = ("constant", "linear", "exponential")
OPTIMIZERS = ("adam", "sgd")


@dataclass
class ReinforceConfig:
    """Settings of :class:`Reinforce`.

    The defaults were chosen by a sweep on the double pendulum with the paper's budget and
    RBF width 1 (sigma in 0.5..10, Adam learning rate 0.002..0.05; docs/double_pendulum.md).

    Attributes:
        epochs: epochs to train (paper: 500).
        rollouts_per_epoch: rollouts per batch (paper: 50).
        sigma: the policy's standard deviation at the first epoch, per input in units of
            the problem's ``input_scale`` (input units when it has none; the arm's is the
            torque of one unit of joint acceleration over a hold).
        sigma_final: its value at the last epoch (``sigma_schedule`` decides the path).
        sigma_schedule: ``constant``, ``linear`` or ``exponential``.
        optimizer: ``adam`` or ``sgd``.
        learning_rate: the optimiser's step size.
        normalize_advantages: divide advantages by their batch standard deviation.
        antithetic: draw the rollouts in mirrored pairs (the same x_0 and v, the noise
            negated) and credit each step against its pair's mean loss: the states' and
            virtual inputs' share of the loss cancels (``rollouts_per_epoch`` even).
    """

    epochs: int = 500
    rollouts_per_epoch: int = 50
    sigma: float = 3.0
    sigma_final: float = 3.0
    sigma_schedule: str = "constant"
    optimizer: str = "adam"
    learning_rate: float = 0.01
    normalize_advantages: bool = True
    antithetic: bool = False

    def validate(self, prefix: str = "learner") -> Self:
        """Raise ConfigError naming the first bad setting.

        Args:
            prefix: the settings' key in the experiment config (``learner``).
        """
        checks.integer(checks.key(prefix, "epochs"), self.epochs)
        checks.integer(checks.key(prefix, "rollouts_per_epoch"), self.rollouts_per_epoch)
        for name in ("sigma", "sigma_final", "learning_rate"):
            checks.positive(checks.key(prefix, name), getattr(self, name))
        checks.one_of(checks.key(prefix, "sigma_schedule"), self.sigma_schedule, SIGMA_SCHEDULES)
        checks.one_of(checks.key(prefix, "optimizer"), self.optimizer, OPTIMIZERS)
        if self.antithetic and self.rollouts_per_epoch % 2:
            raise checks.ConfigError(
                f"{checks.key(prefix, 'rollouts_per_epoch')} must be even with antithetic pairs, got "
                f"{self.rollouts_per_epoch}"
            )
        return self


class SigmaSchedule(Protocol):
    """Settings with a sigma schedule (:class:`ReinforceConfig`, PPO's config)."""

    sigma: float
    sigma_final: float
    sigma_schedule: str


def scheduled(schedule: str, start: float, final: float, epoch: int, epochs: int) -> float:
    """A value going from ``start`` at epoch 0 to ``final`` at epoch ``epochs - 1`` (held
    there after): ``linear``, ``exponential`` (geometric) or ``constant`` (``start``; also
    for an unknown schedule)."""
    fraction = 0.0 if epochs <= 1 else min(epoch / (epochs - 1), 1.0)
    if schedule == "linear":
        return start + fraction * (final - start)
    if schedule == "exponential":
        return start * (final / start) ** fraction
    return start


def sigma_at(config: SigmaSchedule, epoch: int, epochs: int) -> float:
    """The exploration standard deviation at ``epoch`` of ``epochs`` (``constant`` or an
    unknown schedule: ``config.sigma``)."""
    return scheduled(config.sigma_schedule, config.sigma, config.sigma_final, epoch, epochs)


class ScheduledExploration:
    """The exploration REINFORCE and the natural gradient share, for a :class:`Learner`
    whose config has their settings: ``rollouts_per_epoch`` rollouts an epoch, noise of
    standard deviation sigma (on the config's sigma schedule over ``planned_epochs``)
    times the problem's ``input_scale`` per input, mirrored pairs with ``antithetic``.

    A mixin: listed before :class:`Learner` among a learner's bases.
    """

    def sigma(self) -> float:
        """This epoch's sigma (:func:`sigma_at`)."""
        return sigma_at(self.config, self.epoch, self.planned_epochs)

    def num_rollouts(self) -> int:
        return self.config.rollouts_per_epoch

    def noise_std(self) -> np.ndarray:
        return self.sigma() * self.problem.input_scale

    def antithetic_exploration(self) -> bool:
        return self.config.antithetic


class Reinforce(ScheduledExploration, Learner):
    """Gaussian policy u ~ N(u_hat_theta(x, v), sigma² diag(s)²), s the problem's
    ``input_scale``; each action is credited with the
    loss of its own step (l_k depends only on x_k and u_k), minus the batch's average
    (:meth:`ScoredSteps.advantages`).

    Built as every :class:`Learner`, with a :class:`ReinforceConfig` (whose ``epochs`` also
    set the sigma schedule).
    """

    name = "reinforce"
    config: ReinforceConfig

    def _setup(self) -> None:
        self.planned_epochs = self.config.epochs
        self._theta_t = torch.zeros(
            self.problem.parameterization.num_parameters, dtype=torch.float64, requires_grad=True
        )
        self.optimizer = self._make_optimizer()

    def _make_optimizer(self) -> torch.optim.Optimizer:
        """A fresh optimiser of :meth:`update` on ``_theta_t``."""
        optimizer = torch.optim.Adam if self.config.optimizer == "adam" else torch.optim.SGD
        return optimizer([self._theta_t], lr=self.config.learning_rate)

    def divergence_advice(self) -> str:
        c = self.config
        return (
            f"Lower learner.learning_rate (now {c.learning_rate:g}) or learner.sigma (now "
            f"{c.sigma:g}), or choose the basis its defaults were measured on "
            "(`python -m fbl_drake config -o system=SYSTEM -o learner=reinforce` shows it)."
        )

    def update(self, batch: RolloutBatch) -> dict[str, float]:
        """One gradient step on the batch, on one torch thread (:func:`torch_threads`)."""
        with torch_threads(1):
            return self._update(batch)

    def _update(self, batch: RolloutBatch) -> dict[str, float]:
        steps = batch.scored_steps()
        advantage = steps.advantages(self.config.normalize_advantages, self.config.antithetic)
        param = self.problem.parameterization
        with torch.no_grad():
            self._theta_t.copy_(torch.from_numpy(self.theta))
        # The logged u_hat is the policy mean at the current theta; adding
        # (Delta u - Delta u.detach()) keeps its value and gives it Delta u's gradient.
        delta = param.correction_torch(
            self._theta_t, torch.from_numpy(steps.x), torch.from_numpy(steps.v)
        )
        mean = torch.from_numpy(steps.u_hat) + (delta - delta.detach())
        sigma = self.sigma()
        # Each input's residual in units of its scale (exact where the scale is 1).
        scale2 = torch.from_numpy(self.problem.input_scale**2)
        residual2 = (torch.from_numpy(steps.u) - mean) ** 2 / scale2
        log_prob = -0.5 * torch.sum(residual2, dim=-1) / sigma**2
        objective = -torch.mean(torch.from_numpy(advantage) * log_prob)
        self.optimizer.zero_grad()
        objective.backward()
        grad_norm = float(self._theta_t.grad.norm())
        self.optimizer.step()
        self.theta = self._theta_t.detach().numpy().copy()
        return {"sigma": sigma, "grad_norm": grad_norm}

    def _extra_state(self) -> dict[str, Any]:
        return {"optimizer": self.optimizer.state_dict()}

    def _load_extra_state(self, extra: dict[str, Any]) -> None:
        with torch.no_grad():
            self._theta_t.copy_(torch.from_numpy(self.theta))
        self.optimizer.load_state_dict(extra["optimizer"])
