"""PPO: a Gaussian policy around u_hat_theta, GAE(lambda) on a learned value function,
normalised advantages and the clipped surrogate, several epochs of minibatches per batch."""

import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, Self

import numpy as np
import torch

from fbl_drake import checks
from fbl_drake.bases.angle_features import AngleFeatures
from fbl_drake.bases.mlp_correction import FlatMlp
from fbl_drake.bases.parameterization import Parameterization
from fbl_drake.learning.learner import Learner, torch_threads
from fbl_drake.learning.reinforce import SIGMA_SCHEDULES, scheduled, sigma_at
from fbl_drake.learning.rollout_batch import RolloutBatch, ScoredSteps

#: ``learned``: sigma is a trained, state-independent parameter (one per input); the others
#: are the schedules of :func:`fbl_drake.learning.reinforce.sigma_at`.
PPO_SIGMA_SCHEDULES = ("learned", *SIGMA_SCHEDULES)
#: The floating-point types of PPO's policy update (``PPOConfig.dtype``).
PPO_DTYPES = {"float64": torch.float64, "float32": torch.float32}
#: state samples drawn to standardise the value function's features.
VALUE_FEATURE_SAMPLES = 4096
#: the metrics of an update (NaN where a batch had no usable step).
UPDATE_METRICS = (
    "policy_loss",
    "value_loss",
    "grad_norm",
    "clip_fraction",
    "sigma",
    "policy_loss_start",
    "policy_loss_end",
    "approx_kl",
    "entropy",
    "optimiser_steps",
    "kl_stopped",
)


@dataclass
class PPOConfig:
    """Settings of :class:`PPO` (checked when constructed and by :meth:`validate`).

    The budget defaults are the paper's quadrotor (2,500 epochs of 50 rollouts). On the
    double pendulum (2 x 64 MLP, 500 epochs of 50 rollouts) learning rate 1e-3 took the
    held-out loss to 0.027 of the nominal's, 3e-4 to 0.090; two minibatches of 625 per pass
    over the quadrotor's 1,250 transitions cost half of five of 250 (bench/ppo_update.py).

    Attributes:
        epochs: epochs (batches) to train.
        rollouts_per_epoch: rollouts per batch.
        sigma: the policy's standard deviation at the start, in units of the plant's
            ``input_scale`` (input units when it has none).
        sigma_final: its value at the last epoch (scheduled sigma only).
        sigma_schedule: ``learned`` (a log-std parameter per input, trained with theta),
            ``constant``, ``linear`` or ``exponential``.
        learning_rate: Adam's step size for theta (and the log-std) at the first epoch.
        learning_rate_final: the step size at the last epoch (scheduled step size only).
        learning_rate_schedule: ``constant``, ``linear`` or ``exponential``, from
            ``learning_rate`` to ``learning_rate_final`` over ``epochs``; the value
            function's step size follows in proportion.
        value_learning_rate: Adam's step size for the value function.
        gamma: the discount. 0 credits each action with its own step's loss only, which is
            exact here: l_k depends only on x_k and u_k (measured on the quadrotor: 0.99 plateaus at
            0.4..0.8 of the nominal loss on the quadrotor, 0 reaches about 0.01).
        gae_lambda: GAE's lambda (matters only when gamma > 0).
        clip_range: epsilon of the clipped surrogate, ratios beyond 1 +- epsilon give no
            gradient.
        optimisation_epochs: passes over each batch.
        minibatch_size: transitions per optimiser step (the last minibatch of a pass may
            be smaller).
        entropy_coefficient: weight of the policy's entropy bonus (learned sigma only).
        max_grad_norm: gradients are clipped to this norm, for the policy and the value
            function separately.
        target_kl: early stopping of an update (as SB3 and CleanRL): the optimisation passes
            stop at the first minibatch whose approximate KL divergence from the behaviour
            policy exceeds 1.5 x this (``.inf``, the default: never).
        normalize_advantages: standardise advantages over the batch.
        value_hidden_sizes: hidden widths of the value function's tanh MLP.
        dtype: the floating-point type of the policy's update, ``float64`` (default) or
            ``float32``: theta, log sigma and the batch's tensors in the surrogate and its
            gradient (the value function runs in float32 either way). The collection, the
            advantages and the returned theta stay float64; in float32 theta is rounded to
            it at each update. float32 runs the update about 1.4 x faster on the 2-core
            machine (docs/quadrotor.md, where the learned losses of both are compared).
    """

    epochs: int = 2500
    rollouts_per_epoch: int = 50
    sigma: float = 1.0
    sigma_final: float = 1.0
    sigma_schedule: str = "learned"
    learning_rate: float = 1e-3
    learning_rate_final: float = 1e-3
    learning_rate_schedule: str = "constant"
    value_learning_rate: float = 1e-3
    gamma: float = 0.0
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    optimisation_epochs: int = 10
    minibatch_size: int = 625
    entropy_coefficient: float = 0.0
    max_grad_norm: float = 0.5
    target_kl: float = math.inf
    normalize_advantages: bool = True
    value_hidden_sizes: list[int] = field(default_factory=lambda: [64, 64])
    dtype: str = "float64"

    def __post_init__(self) -> None:
        self.validate()

    def validate(self, prefix: str = "learner") -> Self:
        """Raise ConfigError naming the first bad setting.

        Args:
            prefix: the settings' key in the experiment config (``learner``).
        """
        for name in ("epochs", "rollouts_per_epoch", "optimisation_epochs", "minibatch_size"):
            checks.integer(checks.key(prefix, name), getattr(self, name))
        for name in (
            "sigma",
            "sigma_final",
            "learning_rate",
            "learning_rate_final",
            "value_learning_rate",
        ):
            checks.positive(checks.key(prefix, name), getattr(self, name))
        for name in ("gamma", "gae_lambda"):
            value = getattr(self, name)
            if not 0 <= value <= 1:
                raise checks.ConfigError(
                    f"{checks.key(prefix, name)} must be in [0, 1], got {value!r} (gamma 0: per-step credit)"
                )
        if not 0 < self.clip_range < 1:
            raise checks.ConfigError(
                f"{checks.key(prefix, 'clip_range')} must be in (0, 1) (e.g. 0.2), got {self.clip_range!r}"
            )
        checks.positive(checks.key(prefix, "max_grad_norm"), self.max_grad_norm)
        if not (self.target_kl > 0):  # also catches NaN; .inf turns it off
            raise checks.ConfigError(
                f"{checks.key(prefix, 'target_kl')} must be > 0 (.inf: no early stop), got {self.target_kl!r}"
            )
        checks.non_negative(checks.key(prefix, "entropy_coefficient"), self.entropy_coefficient)
        checks.one_of(
            checks.key(prefix, "learning_rate_schedule"),
            self.learning_rate_schedule,
            SIGMA_SCHEDULES,
        )
        checks.one_of(
            checks.key(prefix, "sigma_schedule"), self.sigma_schedule, PPO_SIGMA_SCHEDULES
        )
        checks.one_of(checks.key(prefix, "dtype"), self.dtype, tuple(PPO_DTYPES))
        if not self.value_hidden_sizes or min(self.value_hidden_sizes) < 1:
            raise checks.ConfigError(
                f"{checks.key(prefix, 'value_hidden_sizes')} must list one or more widths >= 1 (e.g. [64, 64]), "
                f"got {self.value_hidden_sizes!r}"
            )
        return self

    @property
    def learns_sigma(self) -> bool:
        return self.sigma_schedule == "learned"

    @property
    def torch_dtype(self) -> torch.dtype:
        """``dtype`` as a torch type."""
        return PPO_DTYPES[self.dtype]


# The loss pieces ------------------------------------------------------------------------


def generalized_advantages(
    rewards: np.ndarray, values: np.ndarray, alive: np.ndarray, gamma: float, lam: float
) -> tuple[np.ndarray, np.ndarray]:
    """GAE(lambda) advantages and returns on an (R, N) grid of rollouts.

    ``alive[r, k]`` marks the steps that happened; a rollout's steps are a prefix of its
    row. Step k is followed by step k + 1 only if ``alive[r, k + 1]``: after a rollout's
    last step (the horizon N, whose objective ends there, or the penalised step at which it
    diverged) nothing is bootstrapped. delta_k = r_k + gamma V_{k+1} - V_k,
    A_k = delta_k + gamma lambda A_{k+1}, returns A_k + V_k. Entries where ``alive`` is
    False are 0 (whatever ``rewards`` and ``values`` hold there).

    Args:
        rewards: (R, N) rewards r_k.
        values: (R, N) value estimates V(s_k).
        alive: (R, N) bool.
        gamma: the discount.
        lam: GAE's lambda.

    Returns:
        (advantages, returns), each (R, N).
    """
    alive = np.asarray(alive, bool)
    rewards = np.where(alive, rewards, 0.0)
    values = np.where(alive, values, 0.0)
    R, N = rewards.shape
    advantages = np.zeros((R, N))
    following = np.zeros(R)  # A_{k+1}
    for k in reversed(range(N)):
        if k + 1 < N:
            continues = alive[:, k + 1]
            next_value = values[:, k + 1]  # 0 where the rollout has ended
        else:
            continues, next_value = np.zeros(R, bool), np.zeros(R)
        delta = rewards[:, k] + gamma * next_value - values[:, k]
        following = np.where(alive[:, k], delta + gamma * lam * continues * following, 0.0)
        advantages[:, k] = following
    return advantages, np.where(alive, advantages + values, 0.0)


def normalised(advantages: np.ndarray) -> np.ndarray:
    """(A - mean A) / (std A + 1e-8), population std; a single advantage becomes 0."""
    advantages = np.asarray(advantages, float)
    return (advantages - advantages.mean()) / (advantages.std() + 1e-8)


def gaussian_log_prob(u: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """log N(u; mean, diag(exp(log_std)²)) over the last axis."""
    z = (u - mean) * torch.exp(-log_std)
    q = u.shape[-1]
    return -0.5 * torch.sum(z**2, dim=-1) - torch.sum(log_std) - 0.5 * q * math.log(2 * math.pi)


def approximate_kl(log_ratio: torch.Tensor) -> float:
    """mean(rho - 1 - log rho) with rho = exp(log_ratio): the low-variance estimate of the
    KL divergence of the behaviour policy from the current one (as SB3, CleanRL)."""
    with torch.no_grad():
        return float(torch.mean(torch.exp(log_ratio) - 1.0 - log_ratio))


def gaussian_entropy(log_std: torch.Tensor) -> torch.Tensor:
    """Entropy of N(., diag(exp(log_std)²)): sum(log_std) + q/2 log(2 pi e)."""
    return torch.sum(log_std) + 0.5 * log_std.numel() * (1.0 + math.log(2 * math.pi))


def clipped_surrogate_loss(
    log_ratio: torch.Tensor, advantages: torch.Tensor, clip_range: float
) -> torch.Tensor:
    """-mean(min(rho A, clip(rho, 1 - eps, 1 + eps) A)) with rho = exp(log_ratio)."""
    ratio = torch.exp(log_ratio)
    clipped = torch.clamp(ratio, 1.0 - clip_range, 1.0 + clip_range)
    return -torch.mean(torch.minimum(ratio * advantages, clipped * advantages))


def value_loss(predicted: torch.Tensor, returns: torch.Tensor) -> torch.Tensor:
    """mean((V - R)²)."""
    return torch.mean((predicted - returns) ** 2)


def minibatches(
    rng: np.random.Generator, size: int, minibatch_size: int, passes: int
) -> Iterator[torch.Tensor]:
    """Indices of ``passes`` shuffled passes over ``range(size)``, ``minibatch_size`` at a
    time (the last minibatch of a pass may be smaller). Each pass's permutation is drawn
    from ``rng`` when its first minibatch is asked for, so stopping early draws no more."""
    for _ in range(passes):
        order = torch.from_numpy(rng.permutation(size))
        for start in range(0, size, minibatch_size):
            yield order[start : start + minibatch_size]


@dataclass
class UpdateData:
    """A batch's usable steps as PPO's update reads them, T rows each (SB3's rollout
    buffer samples, for the whole batch).

    Attributes:
        x: (T, n) states.
        v: (T, q) virtual inputs.
        u: (T, m) applied inputs.
        offset: (T, m) the logged mean minus the behaviour correction (the policy mean
            at any theta is this plus Delta u_theta(x, v)).
        log_prob_old: (T,) the behaviour policy's log-probabilities of the applied noise.
        advantages: (T,) GAE advantages (normalised if configured).
        returns: (T,) the value function's targets, in its dtype.
        value_inputs: (T, F + q) the value function's inputs.
    """

    # The policy's: its mean and log-probabilities at the steps,
    x: torch.Tensor
    v: torch.Tensor
    u: torch.Tensor
    offset: torch.Tensor
    log_prob_old: torch.Tensor
    # the surrogate's weights,
    advantages: torch.Tensor
    # and the value function's.
    returns: torch.Tensor
    value_inputs: torch.Tensor


# The trainable state --------------------------------------------------------------------


class ValueFunction:
    """V(x, v): a tanh MLP (:class:`FlatMlp` layout) on the features z(x) concatenated
    with v (l_k depends on x_k, v_k and u_k), its flat weights one tensor.

    It runs in float32 by default: its values only centre the advantages, and on the
    2-core machine float32 halves its share of an update (the policy stays float64).

    Args:
        features: the feature map z(x).
        num_inputs: q, the size of v (the virtual inputs, not the plant's m inputs).
        hidden_sizes: hidden widths.
        rng: the generator of the initial weights (Glorot uniform, zero biases).
        dtype: the network's floating-point type.
    """

    def __init__(
        self,
        features: AngleFeatures,
        num_inputs: int,
        hidden_sizes: list[int],
        rng: np.random.Generator,
        dtype: torch.dtype = torch.float32,
    ):
        self.features = features
        self.dtype = dtype
        self.network = FlatMlp((features.num_features + num_inputs, *hidden_sizes, 1))
        initial = self.network.initial_parameters(rng, output_scale=1.0)
        self.params = torch.tensor(initial, dtype=dtype, requires_grad=True)

    def inputs(self, x: np.ndarray, v: np.ndarray) -> torch.Tensor:
        """The network's inputs (T, F + q) for states x (T, n) and virtual inputs v (T, q)."""
        z = np.concatenate([self.features(x), v], axis=-1)
        return torch.from_numpy(z).to(self.dtype)

    def __call__(self, inputs: torch.Tensor) -> torch.Tensor:
        """V at ``inputs`` from :meth:`inputs`, shape (T,)."""
        return self.network.forward_torch(self.params, inputs)[..., 0]


class ActorCritic:
    """PPO's trainable state and its update, independent of any diagram.

    The actor is the Gaussian policy u ~ N(u_hat_theta(x, v), diag(sigma²)) with theta the
    correction's parameters and log sigma a parameter (learned sigma) or given per batch
    (scheduled sigma); the critic is a :class:`ValueFunction`. Each has its Adam.

    Args:
        parameterization: the correction family of theta.
        theta: the starting theta.
        value_features: the value function's feature map.
        config: the settings.
        rng: the generator of the value function's initial weights.
        input_scale: the initial sigma is ``config.sigma`` times this, per input (default
            ones).
    """

    def __init__(
        self,
        parameterization: Parameterization,
        theta: np.ndarray,
        value_features: AngleFeatures,
        config: PPOConfig,
        rng: np.random.Generator,
        input_scale: np.ndarray | None = None,
    ):
        self.parameterization = parameterization
        self.config = config
        m, q = parameterization.num_inputs, parameterization.num_outputs
        self.dtype = dtype = config.torch_dtype
        self.theta = torch.tensor(np.asarray(theta, float), dtype=dtype, requires_grad=True)
        scale = np.ones(m) if input_scale is None else np.asarray(input_scale, float)
        log_std = np.log(config.sigma * scale)
        self.log_std = torch.tensor(log_std, dtype=dtype, requires_grad=config.learns_sigma)
        self.value = ValueFunction(value_features, q, list(config.value_hidden_sizes), rng)
        policy_params = [self.theta] + ([self.log_std] if config.learns_sigma else [])
        self.policy_optimizer = torch.optim.Adam(policy_params, lr=config.learning_rate)
        self.value_optimizer = torch.optim.Adam([self.value.params], lr=config.value_learning_rate)

    def sigma(self) -> np.ndarray:
        """The policy's current standard deviations (m,), float64."""
        return np.exp(self.log_std.detach().numpy()).astype(float)

    def set_learning_rate(self, learning_rate: float) -> None:
        """Set the policy's Adam step size, and the value function's in proportion (its
        configured ratio to ``config.learning_rate``)."""
        ratio = self.config.value_learning_rate / self.config.learning_rate
        for group in self.policy_optimizer.param_groups:
            group["lr"] = learning_rate
        for group in self.value_optimizer.param_groups:
            group["lr"] = learning_rate * ratio

    def update(
        self,
        batch: RolloutBatch,
        theta: np.ndarray,
        behaviour_theta: np.ndarray,
        behaviour_std: float | np.ndarray,
        rng: np.random.Generator,
    ) -> tuple[np.ndarray, dict[str, float]]:
        """One PPO update on a batch, on one torch thread; returns (the new theta, metrics).

        Args:
            batch: rollouts collected with the behaviour policy.
            theta: where the update starts (the learner's current theta).
            behaviour_theta: theta the batch was collected with.
            behaviour_std: the collection's noise standard deviation (scalar or (m,)).
            rng: the generator that shuffles minibatches.
        """
        with torch_threads(1):
            steps = batch.scored_steps(finite_prefix=True)
            if len(steps) == 0:
                metrics = dict.fromkeys(UPDATE_METRICS, math.nan)
                metrics.update(sigma=float(np.mean(self.sigma())), optimiser_steps=0)
                return np.asarray(theta, float).copy(), metrics
            data = self._update_data(steps, behaviour_theta, behaviour_std)
            return self._optimise(data, theta, rng)

    def _optimise(
        self, data: UpdateData, theta: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, dict[str, float]]:
        """The passes of minibatch steps from ``theta`` (stopped early by ``target_kl``);
        returns the new theta and the update's metrics."""
        with torch.no_grad():
            self.theta.copy_(torch.from_numpy(np.asarray(theta, float)))  # to self.dtype
            loss_start = float(self._policy_loss(data, slice(None))[0])
        sums = {"policy_loss": 0.0, "value_loss": 0.0, "grad_norm": 0.0, "clip_fraction": 0.0}
        count, kl_stopped = 0, False
        cfg = self.config
        passes = minibatches(rng, len(data.advantages), cfg.minibatch_size, cfg.optimisation_epochs)
        for index in passes:
            step = self._optimisation_step(data, index)
            if step is None:
                kl_stopped = True
                break
            for key, value in step.items():
                sums[key] += value
            count += 1
        metrics = {k: s / count if count else math.nan for k, s in sums.items()}
        with torch.no_grad():
            loss_end, log_ratio = self._policy_loss(data, slice(None))
            metrics.update(
                sigma=float(np.mean(self.sigma())),
                policy_loss_start=loss_start,
                policy_loss_end=float(loss_end),
                approx_kl=approximate_kl(log_ratio),
                entropy=float(gaussian_entropy(self.log_std.detach())),
                optimiser_steps=count,
                kl_stopped=int(kl_stopped),
            )
        return self.theta.detach().numpy().astype(float), metrics

    def _advantages(self, steps: ScoredSteps) -> tuple[torch.Tensor, np.ndarray, np.ndarray]:
        """The value function's inputs at the steps, and their GAE(lambda) advantages
        (normalised if configured) and returns."""
        cfg, alive = self.config, steps.mask
        value_inputs = self.value.inputs(steps.x, steps.v)
        with torch.no_grad():
            values = np.zeros(alive.shape)
            values[alive] = self.value(value_inputs).double().numpy()
        rewards = np.zeros(alive.shape)
        rewards[alive] = -steps.loss
        advantages, returns = generalized_advantages(
            rewards, values, alive, cfg.gamma, cfg.gae_lambda
        )
        advantages, returns = advantages[alive], returns[alive]
        if cfg.normalize_advantages:
            advantages = normalised(advantages)
        return value_inputs, advantages, returns

    def _update_data(
        self, steps: ScoredSteps, behaviour_theta: np.ndarray, behaviour_std: float | np.ndarray
    ) -> UpdateData:
        """The tensors of an update; with a scheduled sigma, sets log sigma to the
        behaviour's."""
        value_inputs, advantages, returns = self._advantages(steps)
        m = self.parameterization.num_inputs
        # The policy mean at a logged step for any theta: the logged mean minus the
        # behaviour correction plus the current one (the nominal part does not change).
        offset = steps.u_hat - self.parameterization.correction(behaviour_theta, steps.x, steps.v)
        log_std_b = torch.from_numpy(np.log(np.broadcast_to(behaviour_std, (m,))).astype(float))
        w_t = torch.from_numpy(steps.exploration)
        if not self.config.learns_sigma:
            with torch.no_grad():
                self.log_std.copy_(log_std_b)
        log_prob_old = gaussian_log_prob(w_t, torch.zeros_like(w_t), log_std_b)  # float64

        def policy_tensor(array: np.ndarray | torch.Tensor) -> torch.Tensor:
            return torch.as_tensor(array).to(self.dtype)  # no copy in float64

        return UpdateData(
            x=torch.from_numpy(steps.x),  # the correction's features are computed from it
            v=torch.from_numpy(steps.v),
            u=policy_tensor(steps.u),
            offset=policy_tensor(offset),
            log_prob_old=policy_tensor(log_prob_old),
            advantages=policy_tensor(advantages),
            returns=torch.from_numpy(returns).to(self.value.dtype),
            value_inputs=value_inputs,
        )

    def _policy_loss(
        self, data: UpdateData, index: torch.Tensor | slice
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The clipped surrogate on the rows ``index`` at the current theta, and the log
        ratios of the current to the behaviour policy there."""
        correction = self.parameterization.correction_torch(
            self.theta, data.x[index], data.v[index]
        )
        mean = data.offset[index] + correction
        log_ratio = gaussian_log_prob(data.u[index], mean, self.log_std) - data.log_prob_old[index]
        surrogate = clipped_surrogate_loss(
            log_ratio, data.advantages[index], self.config.clip_range
        )
        return surrogate, log_ratio

    def _optimisation_step(self, data: UpdateData, index: torch.Tensor) -> dict[str, float] | None:
        """One Adam step of the policy and one of the value function on the minibatch
        ``index``; its losses, gradient norm and clip fraction, or None (and no step) if
        its approximate KL exceeds 1.5 x ``target_kl``."""
        cfg = self.config
        surrogate, log_ratio = self._policy_loss(data, index)
        if math.isfinite(cfg.target_kl) and approximate_kl(log_ratio) > 1.5 * cfg.target_kl:
            return None
        entropy = gaussian_entropy(self.log_std)
        critic_loss = value_loss(self.value(data.value_inputs[index]), data.returns[index])
        self.policy_optimizer.zero_grad()
        self.value_optimizer.zero_grad()
        # The two losses share no parameters: one backward pass serves both.
        (surrogate - cfg.entropy_coefficient * entropy + critic_loss).backward()
        policy_params = self.policy_optimizer.param_groups[0]["params"]
        grad_norm = torch.nn.utils.clip_grad_norm_(policy_params, cfg.max_grad_norm)
        torch.nn.utils.clip_grad_norm_([self.value.params], cfg.max_grad_norm)
        self.policy_optimizer.step()
        self.value_optimizer.step()
        with torch.no_grad():
            clipped = (torch.abs(torch.exp(log_ratio) - 1.0) > cfg.clip_range).double()
        return {
            "policy_loss": float(surrogate.detach()),
            "value_loss": float(critic_loss.detach()),
            "grad_norm": float(grad_norm),
            "clip_fraction": float(clipped.mean()),
        }

    def state_dict(self) -> dict[str, Any]:
        features = self.value.features
        return {
            "log_std": self.log_std.detach().clone(),
            "value": self.value.params.detach().clone(),
            "value_feature_mean": torch.from_numpy(features.mean.copy()),
            "value_feature_scale": torch.from_numpy(features.scale.copy()),
            "policy_optimizer": self.policy_optimizer.state_dict(),
            "value_optimizer": self.value_optimizer.state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any], theta: np.ndarray) -> None:
        with torch.no_grad():
            self.theta.copy_(torch.from_numpy(np.asarray(theta, float)))
            self.log_std.copy_(state["log_std"])
            self.value.params.copy_(state["value"])
        self.value.features.mean = state["value_feature_mean"].numpy().copy()
        self.value.features.scale = state["value_feature_scale"].numpy().copy()
        self.policy_optimizer.load_state_dict(state["policy_optimizer"])
        self.value_optimizer.load_state_dict(state["value_optimizer"])


class PPO(Learner):
    """Proximal policy optimisation of the correction's theta (any parameterization).

    Each epoch collects ``rollouts_per_epoch`` rollouts with u_k = u_hat_theta(x_k, v_k) + w_k,
    w_k ~ N(0, sigma²), rewards r_k = -l_k, and runs :meth:`ActorCritic.update`: GAE(lambda)
    with discount ``gamma`` (default 0: per-step credit), normalised advantages, then
    ``optimisation_epochs`` passes of shuffled minibatches, each one Adam step on the
    clipped surrogate (minus the entropy bonus) and one on the value loss, with gradient
    clipping. The policy mean at a logged step is u_hat_logged - Delta u_theta_b(x, v) +
    Delta u_theta(x, v), theta_b the behaviour parameters, so it is right at every pass;
    behaviour log-probabilities come from the logged noise w = u - u_hat and the
    behaviour sigma. Steps with a loss (``batch.scored``: the valid ones and a divergence's
    penalised step) are the policy's data; a rollout ends at its horizon or divergence
    without bootstrapping (the objective is the sum of its N steps' losses).

    Built as every :class:`Learner`, with a :class:`PPOConfig` (whose ``epochs`` also set a
    sigma schedule); the seed draws all randomness (rollouts, value initialisation,
    shuffling).
    """

    name = "ppo"
    config: PPOConfig

    def _setup(self) -> None:
        problem, factory = self.problem, self.problem.factory
        self.planned_epochs = self.config.epochs
        samples = problem.state_box.sample(self.rng, VALUE_FEATURE_SAMPLES)
        features = AngleFeatures(
            samples.shape[1], factory.angle_indices, samples, factory.feature_indices
        )
        self.actor_critic = ActorCritic(
            problem.parameterization,
            self.theta,
            features,
            self.config,
            self.rng,
            problem.input_scale,
        )

    def sigma(self) -> np.ndarray:
        """This epoch's policy standard deviation, one per input."""
        if self.config.learns_sigma:
            return self.actor_critic.sigma()
        scheduled = sigma_at(self.config, self.epoch, self.planned_epochs)
        return scheduled * self.problem.input_scale

    def num_rollouts(self) -> int:
        return self.config.rollouts_per_epoch

    def noise_std(self) -> np.ndarray:
        return self.sigma()

    def divergence_advice(self) -> str:
        c = self.config
        return (
            f"Lower learner.learning_rate (now {c.learning_rate:g}), learner.clip_range (now "
            f"{c.clip_range:g}) or learner.sigma (now {c.sigma:g}), or set learner.target_kl."
        )

    def learning_rate(self) -> float:
        """This epoch's step size for theta (``config.learning_rate_schedule``)."""
        cfg = self.config
        return scheduled(
            cfg.learning_rate_schedule,
            cfg.learning_rate,
            cfg.learning_rate_final,
            self.epoch,
            self.planned_epochs,
        )

    def update(self, batch: RolloutBatch) -> dict[str, float]:
        """One PPO update on the batch of the last :meth:`collect_rollouts`, at this
        epoch's step size."""
        learning_rate = self.learning_rate()
        self.actor_critic.set_learning_rate(learning_rate)
        self.theta, metrics = self.actor_critic.update(
            batch, self.theta, self.behaviour_theta, self.behaviour_noise_std, self.rng
        )
        metrics["learning_rate"] = learning_rate
        return metrics

    def _extra_state(self) -> dict[str, Any]:
        return self.actor_critic.state_dict()

    def _load_extra_state(self, extra: dict[str, Any]) -> None:
        self.actor_critic.load_state_dict(extra, self.theta)
