"""What a batch of rollouts is asked to do: initial states, virtual inputs, noise."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fbl_drake.plants.plant_factory import StateBox


def sample_unit_ball(rng: np.random.Generator, shape: tuple[int, ...], dim: int) -> np.ndarray:
    """Uniform samples of the unit ball in R^dim, shape ``shape + (dim,)``."""
    direction = rng.standard_normal(shape + (dim,))
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    radius = rng.uniform(size=shape + (1,)) ** (1.0 / dim)
    return direction * radius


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
