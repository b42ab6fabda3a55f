"""Rollout workers: run RolloutRequests through a training diagram, return a RolloutBatch."""

from __future__ import annotations

import abc

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Context

from fbl_drake import checks
from fbl_drake.diagrams.linearizing_law import SetPlantParameters, SetPlantState
from fbl_drake.diagrams.simulation import (
    MIN_STEP_SIZE,
    STATE_BOUND,
    AdvanceDiverges,
    ConfigureSimulator,
)
from fbl_drake.diagrams.training_diagram import TrainingDiagram
from fbl_drake.learning.rollout_batch import RolloutBatch, score_diverged_steps
from fbl_drake.learning.rollout_requests import RolloutRequests


class RolloutWorker(abc.ABC):
    """The one interface of rollout collection; the same requests give the same batch,
    whichever worker (serial, processes, Ray actors) runs them.

    A worker may hold processes or remote actors: :meth:`close` releases them (a no-op for
    in-process workers), and a worker is a context manager that closes on exit.
    """

    @abc.abstractmethod
    def collect(self, theta: np.ndarray | None, requests: RolloutRequests) -> RolloutBatch:
        """Run every request with correction parameters ``theta`` (None: the correction's
        parameters as built, a zero correction for linear bases; no correction if the
        diagram has none)."""

    def statistics(self) -> dict[str, float]:
        """Figures of the source beyond the batches (a robot's message counts and
        latencies), added to each epoch's metrics; a simulator has none."""
        return {}

    def close(self) -> None:  # noqa: B027 (optional hook: in-process workers hold nothing)
        """Release what the worker holds (processes, actors); safe to call twice."""

    def __enter__(self) -> RolloutWorker:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


class SerialRolloutWorker(RolloutWorker):
    """Runs rollouts one after another through one reused Simulator.

    Each rollout resets the context to the diagram's defaults, writes theta, the tables
    of v_k and w_k and x_0, clears the logs, then ``Initialize`` and ``AdvanceTo``. A rollout
    whose integration fails or whose state turns non-finite ends early: its failed step
    gets ``divergence_penalty`` as its loss, or the batch's worst completed loss if that is
    larger, and the rest are masked out.

    :meth:`collect_shard` is collection without that last, batch-wide step
    (``score_diverged_steps``): parallel workers run it on slices of the requests and
    merge the slices with ``merge_shards``, which gives this worker's ``collect`` exactly.

    Args:
        training: a built training diagram.
        divergence_penalty: the finite loss given to the step at which a rollout diverged.
        integrator_accuracy: the error-controlled integrator's target accuracy.
        state_bound: states beyond this magnitude count as diverged.
        min_step_size: the integrator gives up (the rollout counts as diverged) rather than
            take smaller steps, so a violently diverging rollout ends at once.
    """

    def __init__(
        self,
        training: TrainingDiagram,
        divergence_penalty: float = 100.0,
        integrator_accuracy: float = 1e-4,
        state_bound: float = STATE_BOUND,
        min_step_size: float = MIN_STEP_SIZE,
    ):
        integrator_accuracy = checks.positive("integrator_accuracy", integrator_accuracy)
        self.training = training
        self.divergence_penalty = checks.non_negative("divergence_penalty", divergence_penalty)
        self.state_bound = float(state_bound)
        diagram = training.diagram
        self._simulator = Simulator(diagram)
        self._integrator_settings = (integrator_accuracy, float(min_step_size))
        self._context = self._simulator.get_mutable_context()
        self._default_context = diagram.CreateDefaultContext()
        # Each rollout starts from this context: the plant's parameters are set here once.
        plant = training.plant
        SetPlantParameters(plant, self._default_context_of(plant), training.plant_parameters)
        ctx = self._context
        self._plant_context = training.plant.GetMyMutableContextFromRoot(ctx)
        self._v_context = training.virtual_input.GetMyContextFromRoot(ctx)
        self._w_context = training.exploration_noise.GetMyContextFromRoot(ctx)
        correction = training.law.correction
        self._theta = None  # the correction's parameters of the running collection
        self._built_theta = (
            None
            if correction is None
            else correction.GetTheta(self._default_context_of(correction))
        )
        self._n = training.xi_map.num_states
        self._q = training.reference.num_inputs
        self._m = training.exploration_noise.get_output_port().size()

    @property
    def context(self) -> Context:
        """The root Context its Simulator advances, reused by every rollout."""
        return self._context

    def collect(self, theta: np.ndarray | None, requests: RolloutRequests) -> RolloutBatch:
        return score_diverged_steps(self.collect_shard(theta, requests), self.divergence_penalty)

    def collect_shard(self, theta: np.ndarray | None, requests: RolloutRequests) -> RolloutBatch:
        """:meth:`collect` without the batch-wide scoring of diverged steps: a diverged
        rollout's failing step holds ``divergence_penalty`` itself.

        Args:
            theta: the correction's parameters (None: as built).
            requests: this shard's rollouts.
        """
        training, N = self.training, requests.num_steps
        if N > training.num_steps:
            raise ValueError(
                f"requests have {N} steps; the diagram holds at most {training.num_steps}"
            )
        sizes = (requests.x0.shape[1], requests.v.shape[2], requests.w.shape[2])
        if sizes != (self._n, self._q, self._m):
            raise ValueError(
                f"requests are for (n, q, m) = {sizes} (states, v, w), the plant has "
                f"({self._n}, {self._q}, {self._m})"
            )
        correction = training.law.correction
        if theta is not None and correction is None:
            raise ValueError("theta given but the training diagram has no learned correction")
        if correction is not None:
            # None: the correction's parameters as built (zero correction for linear bases).
            theta = self._built_theta if theta is None else theta
            correction.SetTheta(self._default_context_of(correction), theta)
            self._theta = correction.GetTheta(self._default_context_of(correction))
        R, n, q, m = requests.num_rollouts, self._n, self._q, self._m
        batch = RolloutBatch.empty(R, N, n, m, q)
        batch.v[:] = requests.v
        pad = (np.zeros((training.num_steps - N, q)), np.zeros((training.num_steps - N, m)))
        for r in range(R):
            self._run_one(requests, r, pad, batch)
        if batch.valid.any():  # where the controller regularised a near-singular A(x_k)
            states = batch.x[:, :N][batch.valid]
            batch.regularized[batch.valid] = training.law.controller.RegularizedStates(states)
        return batch

    def _configure_integrator(self) -> None:
        """Reset the integrator and apply the settings (:func:`ConfigureSimulator`), before
        every rollout."""
        ConfigureSimulator(self._simulator, *self._integrator_settings)

    def _default_context_of(self, system):
        return system.GetMyMutableContextFromRoot(self._default_context)

    def _run_one(
        self,
        requests: RolloutRequests,
        r: int,
        pad: tuple[np.ndarray, np.ndarray],
        batch: RolloutBatch,
    ) -> None:
        training, ctx, dt = self.training, self._context, self.training.reference.dt
        N = requests.num_steps
        ctx.SetTimeStateAndParametersFrom(self._default_context)
        SetPlantState(training.plant, self._plant_context, requests.x0[r])
        v, w = requests.v[r], requests.w[r]
        if len(pad[0]):  # requests shorter than the diagram's tables: zero rows after them
            v, w = np.vstack([v, pad[0]]), np.vstack([w, pad[1]])
        training.virtual_input.SetTable(self._v_context, v)
        training.exploration_noise.SetTable(self._w_context, w)
        loggers = training.loggers
        for logger in loggers.values():
            logger.FindMutableLog(ctx).Clear()
        self._configure_integrator()
        failed = AdvanceDiverges(self._simulator, N * dt, initialize=True)
        logs = training.LoggedSignals(ctx)  # samples at t_0..t_N (fewer if it failed)
        x, u_hat, u, loss = logs["x"], logs["u_hat"], logs["u"], logs["loss"]
        if not failed and self._record_whole(r, N, x, u_hat, u, loss, batch):
            return
        steps = max(min(len(x), len(u), len(loss)) - 1, 0)
        steps = min(steps, N)
        # Step k is completed when x_{k+1}, u_k (logged at t_{k+1}) and l_k are finite and
        # the state within bounds, and every step before it is.
        x_next, u_next, loss_next = x[1 : steps + 1], u[1 : steps + 1], loss[1 : steps + 1]
        finite = (
            np.all(np.isfinite(x_next), axis=1)
            & np.all(np.abs(x_next) < self.state_bound, axis=1)
            & np.all(np.isfinite(u_next), axis=1)
            & np.isfinite(loss_next)
        )
        completed = steps if finite.all() else int(np.argmin(finite))
        ok = np.zeros(N, bool)
        ok[:completed] = True
        logged = min(completed + 1, len(x))  # x_0 is missing only if Initialize failed
        batch.x[r, :logged] = x[:logged]
        batch.u_hat[r, :completed] = u_hat[:completed]
        batch.u[r, :completed] = u[1 : completed + 1]
        batch.loss[r, :completed] = loss[1 : completed + 1]
        batch.valid[r] = ok
        batch.scored[r, :completed] = True
        if failed or completed < N:
            self._score_failed_step(requests, r, completed, x, u_hat, batch)

    def _record_whole(
        self,
        r: int,
        N: int,
        x: np.ndarray,
        u_hat: np.ndarray,
        u: np.ndarray,
        loss: np.ndarray,
        batch: RolloutBatch,
    ) -> bool:
        """Record rollout r at once if all its N steps completed (every sample logged,
        finite and within the state bound, as the step-by-step checks would find); False,
        recording nothing, otherwise."""
        if not (len(x) == len(u) == len(loss) == N + 1 and len(u_hat) >= N):
            return False
        # NaN and inf fail the comparison, so the bound also checks that x is finite.
        if not (
            np.abs(x[1:]).max() < self.state_bound
            and np.isfinite(u[1:]).all()
            and np.isfinite(loss[1:]).all()
        ):
            return False
        batch.x[r] = x
        batch.u_hat[r] = u_hat[:N]
        batch.u[r] = u[1:]
        batch.loss[r] = loss[1:]
        batch.valid[r] = True
        batch.scored[r] = True
        return True

    def _score_failed_step(
        self,
        requests: RolloutRequests,
        r: int,
        k: int,
        x: np.ndarray,
        u_hat: np.ndarray,
        batch: RolloutBatch,
    ) -> None:
        """The step k that failed is scored with the penalty; its action is known."""
        batch.diverged[r] = True
        batch.loss[r, k] = self.divergence_penalty
        batch.scored[r, k] = True
        u_hat_k = u_hat[k] if k < len(u_hat) else None
        if u_hat_k is None and self.training.blocks == "drake" and k < len(x):
            u_hat_k = self._failed_u_hat(x[k], requests.v[r, k])
        if u_hat_k is not None:
            batch.u_hat[r, k] = u_hat_k
            batch.u[r, k] = u_hat_k + requests.w[r, k]

    def _failed_u_hat(self, x: np.ndarray, v: np.ndarray) -> np.ndarray | None:
        """u_hat(x_k, v_k) of a failed step that the C++ form's held log does not hold,
        from the law's numpy methods (the diagram's adder of u_m and Delta u, the same
        sum); None where the law cannot be evaluated there, as the Python form's log
        then holds no sample."""
        law = self.training.law
        try:
            u_hat = law.controller.CalcControl(x, v)
            if law.correction is not None:
                u_hat = u_hat + law.correction.parameterization.correction(self._theta, x, v)
        except (ArithmeticError, ValueError, RuntimeError):
            return None
        return np.asarray(u_hat, float)
