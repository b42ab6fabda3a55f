"""A Gymnasium environment over the training diagram: :class:`LinearizationEnv`."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from pydrake.systems.analysis import Simulator

from fbl_drake import checks
from fbl_drake.diagrams.linearizing_law import SetPlantParameters, SetPlantState
from fbl_drake.diagrams.simulation import STATE_BOUND, AdvanceDiverges, ConfigureSimulator
from fbl_drake.diagrams.training_diagram import BuildTrainingDiagram
from fbl_drake.learning.problem import LinearizationProblem
from fbl_drake.learning.rollout_requests import sample_unit_ball

ACTIONS = ("correction", "input")
#: Holds per episode of a problem whose training rollouts are one hold (the arm's): an
#: episode of one step is no sequential task (Gymnasium's checker refuses it); five holds
#: are the double pendulum's training rollout.
ONE_HOLD_EPISODE_STEPS = 5


class LinearizationEnv(gymnasium.Env):
    """One rollout of the learning problem as a Gymnasium episode.

    The episode runs the problem's *nominal* training diagram (plant, nominal linearizing
    law, zero-order hold, loss) for ``episode_steps`` samples: by default a training
    rollout's ``problem.num_steps``, or :data:`ONE_HOLD_EPISODE_STEPS` holds where a
    training rollout is one hold (the arm's families; their learners' rollouts stay one
    hold). Each step k:

    - observation: ``(x_k, v_k)``, the plant state and this step's virtual input
      (float32, in ``[-state_bound, state_bound]`` and the unit box; after the last step
      ``v`` is zero);
    - action: a in ``[-1, 1]^m`` (m, the plant's inputs) (clipped), scaled by ``action_scale``: with
      ``action="correction"`` (default) the correction Δu_k = ``action_scale`` a, applied
      as u_k = u_m(x_k, v_k) + Δu_k, where u_m is the nominal law's input (what the paper's
      learned correction û_θ − u_m adds); with ``action="input"`` the full input
      u_k = ``action_scale`` a. The action enters the diagram where the exploration noise
      w_k does (u = û + w), so the loss is exactly the one a ``SerialRolloutWorker`` logs
      for the same x_0, v and w = Δu;
    - reward: −ℓ̄_k, the per-step loss, read at t_{k+1};
    - the episode is truncated after ``episode_steps`` steps; it terminates early,
      with reward −``problem.divergence_penalty``, if the rollout diverges (integration
      fails, or the state leaves ``state_bound``).

    ``reset(seed=...)`` draws x_0 from the problem's state box and v_0..v_{N−1} (N =
    ``episode_steps``) uniformly on the unit ball from the environment's seeded generator
    (both in the reset's ``info``: ``x0``, ``v``).

    Drake's ``pydrake.gym.DrakeGymEnv`` is not used: it drives an exported action input
    port with one fixed value per step, while the training diagram takes its per-step
    inputs (v_k, w_k) from tables in the Context and the observation needs this episode's
    v_k; the Gymnasium API is implemented directly on a reused Simulator instead.

    Args:
        problem: the learning problem (its nominal model, dt, N, X and penalty).
        action: ``correction`` (Δu) or ``input`` (u).
        action_scale: input units of an action of 1: one number, or one per input.
        state_bound: states beyond this magnitude count as diverged.
        episode_steps: holds per episode (None: ``problem.num_steps``, or
            :data:`ONE_HOLD_EPISODE_STEPS` if that is 1).
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        problem: LinearizationProblem,
        action: str = "correction",
        action_scale: float | Sequence[float] = 10.0,
        state_bound: float = STATE_BOUND,
        episode_steps: int | None = None,
    ):
        if action not in ACTIONS:
            raise checks.ConfigError(f"action {action!r} unknown; expected one of {ACTIONS}")
        scale = np.asarray(action_scale, float).reshape(-1)
        if not (np.all(np.isfinite(scale)) and np.all(scale > 0)):
            raise checks.ConfigError(f"action_scale must be finite and > 0, got {action_scale}")
        if not (math.isfinite(state_bound) and state_bound > 0):
            raise checks.ConfigError(f"state_bound must be finite and > 0, got {state_bound}")
        if episode_steps is None:
            episode_steps = problem.num_steps if problem.num_steps > 1 else ONE_HOLD_EPISODE_STEPS
        #: Holds per episode.
        self.episode_steps = checks.integer("episode_steps", episode_steps)
        self.problem = problem
        self.action = action
        self.state_bound = float(state_bound)
        # The Python tables: an episode writes w between steps of one Context, which a
        # HeldTableSource (its table in the System, not the Context) does not invalidate.
        training = BuildTrainingDiagram(
            **problem.loop_arguments("nominal"), num_steps=self.episode_steps, blocks="python"
        )
        self._training = training
        self._n, self._q = training.xi_map.num_states, training.reference.num_inputs
        self._m = problem.num_inputs  # the plant's inputs: actions are in u-space
        if scale.size not in (1, self._m):
            raise checks.ConfigError(
                f"action_scale has {scale.size} entries; expected 1 or one per input ({self._m})"
            )
        #: Input units of an action of 1, per input (m,).
        self.action_scale = np.broadcast_to(scale, (self._m,)).copy()
        self._N, self._dt = self.episode_steps, training.reference.dt
        high = np.concatenate(
            [np.full(self._n, self.state_bound), np.full(self._q, problem.virtual_input_radius)]
        ).astype(np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (self._m,), np.float32)
        self._simulator = Simulator(training.diagram)
        self._context = self._simulator.get_mutable_context()
        self._default_context = training.diagram.CreateDefaultContext()
        SetPlantParameters(
            training.plant,
            training.plant.GetMyMutableContextFromRoot(self._default_context),
            training.plant_parameters,
        )
        self._plant_context = training.plant.GetMyMutableContextFromRoot(self._context)
        self._v_context = training.virtual_input.GetMyContextFromRoot(self._context)
        self._w_context = training.exploration_noise.GetMyContextFromRoot(self._context)
        padded = training.num_steps
        self._v = np.zeros((padded, self._q))
        self._w = np.zeros((padded, self._m))
        self._k = 0
        self._x = np.zeros(self._n)
        self._done = True

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        rng = self.np_random
        x0 = self.problem.state_box.sample(rng, 1)[0]
        self._v[:] = 0.0
        radius = self.problem.virtual_input_radius
        self._v[: self._N] = radius * sample_unit_ball(rng, (self._N,), self._q)
        self._w[:] = 0.0
        training, ctx = self._training, self._context
        ctx.SetTimeStateAndParametersFrom(self._default_context)
        SetPlantState(self._training.plant, self._plant_context, x0)
        training.virtual_input.SetTable(self._v_context, self._v)
        training.exploration_noise.SetTable(self._w_context, self._w)
        for logger in training.loggers.values():
            logger.FindMutableLog(ctx).Clear()
        ConfigureSimulator(self._simulator, self.problem.integrator_accuracy)
        self._k, self._x, self._done = 0, x0, False
        # Initialize() waits for the first action: the hold samples u_0 = u_m + w_0.
        return self._observation(), {"x0": x0.copy(), "v": self._v[: self._N].copy()}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._done:
            raise RuntimeError("the episode is over: call reset() first")
        k, training, ctx = self._k, self._training, self._context
        a = self.action_scale * np.clip(np.asarray(action, float).reshape(self._m), -1.0, 1.0)
        if self.action == "input":
            u_m = training.diagram.GetOutputPort("u_hat").Eval(ctx)
            a = a - u_m
        self._w[k] = a
        training.exploration_noise.SetTable(self._w_context, self._w)
        failed = AdvanceDiverges(self._simulator, (k + 1) * self._dt, initialize=k == 0)
        x_log = training.loggers["x"].FindLog(ctx).data()
        loss_log = training.LoggedLosses(ctx)
        if not failed and x_log.shape[1] > k + 1 and loss_log.size > k + 1:
            x, loss = x_log[:, k + 1], float(loss_log[k + 1])
            failed = not (
                np.all(np.isfinite(x))
                and np.all(np.abs(x) < self.state_bound)
                and math.isfinite(loss)
            )
        else:
            failed = True
        self._k = k + 1
        info: dict[str, Any] = {"diverged": failed}
        if failed:
            self._done = True
            return self._observation(), -float(self.problem.divergence_penalty), True, False, info
        self._x = x
        info["loss"] = loss
        truncated = self._k >= self._N
        self._done = truncated
        return self._observation(), -loss, False, truncated, info

    def _observation(self) -> np.ndarray:
        v = self._v[self._k] if self._k < self._N else np.zeros(self._q)
        return np.concatenate([self._x, v]).astype(np.float32)
