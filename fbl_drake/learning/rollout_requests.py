"""What a batch of rollouts is asked to do: initial states, virtual inputs, noise."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fbl_drake.plants.plant_factory import StateBox


def sample_unit_ball(rng: np.random.Generator, shape: tuple[int, ...], dim: int) -> np.ndarray:
    """Uniform samples of the unit ball in R^dim, shape ``shape + (dim,)``."""
    direction = rng.standard_normal(shape + (dim,))
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    radius = rng.uniform(size=shape + (1,)) ** (1.0 / dim)
    return direction * radius


def scaled_into_ball(v: np.ndarray, radius: float) -> np.ndarray:
    """``v`` (a point, or points along the last axis) scaled onto the ball of ``radius``
    about 0 where it lies outside it, unchanged inside it."""
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    return v * (radius / np.maximum(norm, radius))


def step_within_ball(base: np.ndarray, step: np.ndarray, radius: float) -> np.ndarray:
    """``base + s step`` with the largest s in [0, 1] that keeps it in the ball of
    ``radius`` about 0 (``base`` itself where it lies outside the ball); points along the
    last axis. The robot's commanded v: the motion's acceleration kept whole, the
    request's draw from V shortened so that v stays in V where the motion leaves room."""
    base, step = np.asarray(base, float), np.asarray(step, float)
    if base.ndim == 1:  # one command (the robot's loop): scalars, no temporaries
        c = float(base @ base) - radius**2
        if c >= 0.0:
            return base
        end = base + step
        if float(end @ end) <= radius**2:
            return end
        a, b = float(step @ step), float(base @ step)
        return base + ((math.sqrt(max(b * b - a * c, 0.0)) - b) / a) * step
    a = np.einsum("...i,...i->...", step, step)
    b = np.einsum("...i,...i->...", base, step)
    c = np.einsum("...i,...i->...", base, base) - radius**2
    with np.errstate(divide="ignore", invalid="ignore"):
        root = (np.sqrt(np.maximum(b * b - a * c, 0.0)) - b) / a
    s = np.where(c >= 0.0, 0.0, np.where(a > 0.0, np.clip(root, 0.0, 1.0), 1.0))
    return base + s[..., None] * step


@dataclass(frozen=True)
class RolloutRequests:
    """Inputs of R rollouts of N samples each.

    Args:
        x0: (R, n) initial states.
        v: (R, N, q) virtual inputs v_k.
        w: (R, N, m) exploration noise w_k added to the applied input (m >= q plant
            inputs).
    """

    x0: np.ndarray
    v: np.ndarray
    w: np.ndarray

    def __post_init__(self) -> None:
        if (
            self.x0.ndim != 2
            or self.v.ndim != 3
            or self.w.ndim != 3
            or self.v.shape[:2] != self.w.shape[:2]
        ):
            raise ValueError(
                f"requests need x0 (R, n), v (R, N, q) and w (R, N, m) of one R and N; got "
                f"{self.x0.shape}, {self.v.shape}, {self.w.shape}"
            )
        if self.w.shape[2] < self.v.shape[2]:
            raise ValueError(
                f"requests have w of {self.w.shape[2]} inputs (m) for v of {self.v.shape[2]} "
                "outputs (q): a plant needs at least as many inputs as outputs (m >= q)"
            )
        if self.v.shape[0] != self.x0.shape[0]:
            raise ValueError(f"x0 has {self.x0.shape[0]} rollouts but v has {self.v.shape[0]}")
        for name in ("x0", "v", "w"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ValueError(f"rollout requests: {name} holds non-finite values")

    @property
    def num_rollouts(self) -> int:
        return self.x0.shape[0]

    @property
    def num_steps(self) -> int:
        return self.v.shape[1]

    @staticmethod
    def sample(
        rng: np.random.Generator,
        state_box: StateBox,
        num_rollouts: int,
        num_steps: int,
        num_inputs: int,
        noise_std: float | np.ndarray = 0.0,
        v_radius: float = 1.0,
        antithetic: bool = False,
        num_outputs: int | None = None,
    ) -> RolloutRequests:
        """x0 ~ X (the box), v_k uniform on the ball of radius ``v_radius`` (V) in R^q,
        w_k ~ N(0, noise_std²) in R^m (m = ``num_inputs``, q = ``num_outputs``, default m).

        With ``antithetic``, the second half of the rollouts repeats the first half's x0
        and v with the noise negated (rollout i + R/2 is rollout i's mirror): the pair's
        mean loss is then a baseline that the states and virtual inputs do not move
        (:meth:`ScoredSteps.advantages`). ``num_rollouts`` must be even.
        """
        if not antithetic:
            x0 = state_box.sample(rng, num_rollouts)
            q = num_inputs if num_outputs is None else num_outputs
            v = v_radius * sample_unit_ball(rng, (num_rollouts, num_steps), q)
            w = rng.standard_normal((num_rollouts, num_steps, num_inputs)) * noise_std
            return RolloutRequests(x0, v, w)
        if num_rollouts % 2:
            raise ValueError(f"antithetic rollouts come in pairs: got {num_rollouts} rollouts")
        half = RolloutRequests.sample(
            rng,
            state_box,
            num_rollouts // 2,
            num_steps,
            num_inputs,
            noise_std,
            v_radius,
            num_outputs=num_outputs,
        )
        return RolloutRequests(
            np.concatenate([half.x0, half.x0]),
            np.concatenate([half.v, half.v]),
            np.concatenate([half.w, -half.w]),
        )
