"""Natural policy gradient for corrections linear in theta: REINFORCE preconditioned by the
Fisher matrix, with a trust-region step size.

For the Gaussian policy u ~ N(u_hat_theta(x, v), sigma² I) with u_hat_theta = u_m + Psi theta
(Psi = I_q (x) psi^T, theta output by output), grad_theta log pi = Psi^T (u - u_hat) / sigma²
and the Fisher matrix is F = E[Psi^T Psi] / sigma² = I_q (x) G / sigma², G = E[psi psi^T]
over the visited (x, v): the Gram matrix of the persistency-of-excitation report. The
update solves (F + damping) n = g for each output's block and steps theta += eta n with eta
chosen so that the batch's mean KL divergence between the old and new policies,
(1/2) eta² n^T F n, equals ``max_kl``.
"""

import math
from dataclasses import dataclass
from typing import Self

import numpy as np
import torch

from fbl_drake import checks
from fbl_drake.learning.learner import Learner
from fbl_drake.learning.reinforce import ReinforceConfig, ScheduledExploration
from fbl_drake.learning.rollout_batch import RolloutBatch


@dataclass
class NaturalGradientConfig(ReinforceConfig):
    """Settings of :class:`NaturalGradient` (the REINFORCE ones, less the optimiser's, and:)

    The defaults come from a small sweep on the double pendulum with the paper's budget
    (500 epochs x 50 rollouts) and 150 RBFs of widths 0.25..2 (docs/analysis.md).

    Attributes:
        max_kl: the trust region: mean KL divergence between successive policies.
        damping: added to G's diagonal, relative to G's mean diagonal.
        fisher_decay: G is a running average over epochs, G <- decay G + (1 - decay)
            G_batch (0: the batch's alone; one batch of 250 transitions estimates a
            450 x 450 G poorly).
    """

    sigma: float = 1.0
    sigma_final: float = 1.0
    max_kl: float = 0.01
    damping: float = 1e-3
    fisher_decay: float = 0.99

    def validate(self, prefix: str = "learner") -> Self:
        """Raise ConfigError naming the first bad setting.

        Args:
            prefix: the settings' key in the experiment config (``learner``).
        """
        super().validate(prefix)
        for name in ("max_kl", "damping"):
            checks.positive(checks.key(prefix, name), getattr(self, name))
        if not 0 <= self.fisher_decay < 1:
            raise checks.ConfigError(
                f"{checks.key(prefix, 'fisher_decay')} must be in [0, 1), got {self.fisher_decay}"
            )
        return self


def natural_gradient_step(
    psi: np.ndarray,
    residual: np.ndarray,
    advantage: np.ndarray,
    sigma: float | np.ndarray,
    max_kl: float,
    damping: float,
    gram: np.ndarray | None = None,
) -> tuple[np.ndarray, dict[str, float]]:
    """The trust-region natural-gradient step on one batch.

    Args:
        psi: (T, D) designs psi(x_k, v_k) of the scored steps.
        residual: (T, m) u_k - u_hat_k (the exploration that was applied, m inputs).
        advantage: (T,) advantages (reward minus baseline, normalised or not).
        sigma: the policy's standard deviation: one for every input, or one per input.
        max_kl: the step's mean KL divergence.
        damping: relative damping of G.
        gram: G = E[psi psi^T] to use (default: the batch's, psi^T psi / T).

    Returns:
        The step in theta (m D, input by input of Delta u) and its metrics: the gradient's norm,
        eta, and the KL the step makes.
    """
    T, D = psi.shape
    sigmas = np.broadcast_to(np.asarray(sigma, float), (residual.shape[1],))
    if np.all(sigmas == sigmas[0]):
        sigma = float(sigmas[0])
        # g = E[A grad log pi] = E[A Psi^T (u - u_hat)] / sigma²; block i is E[A psi r_i] / sigma².
        g = (psi * advantage[:, None]).T @ residual / (T * sigma**2)  # (D, q)
        G = psi.T @ psi / T if gram is None else gram
        fisher = G / sigma**2
        damped = fisher + damping * np.trace(fisher) / D * np.eye(D)
        n = np.linalg.solve(damped, g)  # (D, q): each output's block of F^-1 g
        curvature = float(np.sum(n * (fisher @ n)))  # n^T F n
    else:
        # Input i's block of F is G / sigma_i², so its damped inverse times g_i is
        # sigma_i² (G + damping tr(G)/D I)^-1 g_i.
        g = (psi * advantage[:, None]).T @ residual / (T * sigmas**2)
        G = psi.T @ psi / T if gram is None else gram
        n = np.linalg.solve(G + damping * np.trace(G) / D * np.eye(D), g * sigmas**2)
        curvature = float(np.sum(n * (G @ n) / sigmas**2))
    eta = math.sqrt(2.0 * max_kl / curvature) if curvature > 0 else 0.0
    step = (eta * n).T.ravel()
    return step, {"grad_norm": float(np.linalg.norm(g)), "eta": eta, "kl": 0.5 * eta**2 * curvature}


class NaturalGradient(ScheduledExploration, Learner):
    """REINFORCE's policy, rollouts and per-step credit (:class:`ScheduledExploration`,
    :meth:`ScoredSteps.advantages`), with the natural-gradient step instead of an
    optimiser's.

    Built as every :class:`Learner`, with a :class:`NaturalGradientConfig` (whose
    ``epochs`` also set the sigma schedule) and a problem whose parameterization is linear
    in theta.
    """

    name = "natural-gradient"
    needs_linear_correction = True
    config: NaturalGradientConfig

    def _setup(self) -> None:
        self.planned_epochs = self.config.epochs
        # The step is F^-1 g scaled to the trust region: no torch optimiser (building one
        # would also import torch's compiler stack, seconds, for nothing).
        self._gram: np.ndarray | None = None  # the running average of G

    def divergence_advice(self) -> str:
        c = self.config
        return (
            f"Lower learner.max_kl (now {c.max_kl:g}) or learner.sigma (now {c.sigma:g}), "
            f"or raise learner.damping (now {c.damping:g})."
        )

    def update(self, batch: RolloutBatch) -> dict[str, float]:
        cfg = self.config
        steps = batch.scored_steps()
        advantage = steps.advantages(cfg.normalize_advantages, cfg.antithetic)
        sigma = self.noise_std()
        psi = self.problem.parameterization.design(steps.x, steps.v)
        gram = psi.T @ psi / len(psi)
        decay = cfg.fisher_decay
        self._gram = gram if self._gram is None else decay * self._gram + (1 - decay) * gram
        step, metrics = natural_gradient_step(
            psi, steps.exploration, advantage, sigma, cfg.max_kl, cfg.damping, self._gram
        )
        self.theta = self.theta + step
        return {"sigma": self.sigma(), **metrics}

    def _extra_state(self) -> dict:
        gram = None if self._gram is None else torch.from_numpy(self._gram.copy())
        return {"gram": gram}

    def _load_extra_state(self, extra: dict) -> None:
        self._gram = None if extra["gram"] is None else extra["gram"].numpy().copy()
