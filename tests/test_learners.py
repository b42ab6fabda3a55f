"""Learners on a small budget: learning sanity, determinism, checkpoints, resume, bad settings."""

import io
import math
import os
import pickle

import numpy as np
import pytest
import torch
from batch_helpers import fixed_rollout_loss
from state_helpers import assert_same_state

from fbl_drake.bases.parameterization import Parameterization
from fbl_drake.experiments.config import EvaluationConfig, load_config
from fbl_drake.experiments.evaluation import Evaluator
from fbl_drake.experiments.train_job import build_problem
from fbl_drake.learning.checkpoint import FORMAT, load_checkpoint, save_checkpoint
from fbl_drake.learning.least_squares import LeastSquares, LeastSquaresConfig
from fbl_drake.learning.natural_gradient import NaturalGradient, NaturalGradientConfig
from fbl_drake.learning.problem import LinearizationProblem
from fbl_drake.learning.reinforce import Reinforce, ReinforceConfig, sigma_at
from fbl_drake.learning.rollout_batch import RolloutBatch
from fbl_drake.learning.rollout_requests import RolloutRequests

WALL_TIME_FIELDS = ("time_simulation_s", "time_update_s")
LEARNERS = ("least-squares", "reinforce")


PROBLEM_OVERRIDES = ["basis=rbf", "basis.num_functions=30"]


@pytest.fixture(scope="module")
def evaluator(problem):
    return Evaluator(problem, EvaluationConfig(num_samples=100))


def make(problem, name: str, seed: int = 0, epochs: int = 3):
    """A small learner of the kind ``name``."""
    if name == "reinforce":
        config = ReinforceConfig(epochs=epochs, rollouts_per_epoch=8)
        return Reinforce(problem, config, seed=seed)
    if name == "natural-gradient":
        config = NaturalGradientConfig(epochs=epochs, rollouts_per_epoch=8, fisher_decay=0.5)
        return NaturalGradient(problem, config, seed=seed)
    return LeastSquares(
        problem, LeastSquaresConfig(rounds=epochs, rollouts_per_round=20), seed=seed
    )


def without_wall_time(history):
    return [{k: v for k, v in row.items() if k not in WALL_TIME_FIELDS} for row in history]


# Learning sanity -------------------------------------------------------------------------


def test_least_squares_lowers_the_heldout_loss_well_below_the_nominal(problem, evaluator):
    learner = LeastSquares(problem, LeastSquaresConfig(rounds=2, rollouts_per_round=100), seed=1)
    start = evaluator.evaluate(learner.theta)
    assert start.normalised == pytest.approx(1.0)  # theta = 0 is the nominal controller
    history = learner.learn()
    result = evaluator.evaluate(learner.theta)
    # Measured: nominal 0.19, ideal 3.5e-5, learned 0.055 (normalised 0.29, gap closed 0.71);
    # seeds 0, 2, 3 give normalised 0.16, 0.34, 0.11.
    assert result.ideal < 1e-3 * result.nominal
    assert result.normalised < 0.5
    assert result.gap_closed > 0.5
    assert [row["epoch"] for row in history] == [1, 2]
    assert [row["data"] for row in history] == [500, 1000]  # 100 rollouts x 5 steps per round
    assert all(row["transitions"] == 500 and row["diverged"] == 0 for row in history)
    assert all(np.isfinite(row["holdout_rms"]) and row["ridge"] > 0 for row in history)


def test_reinforce_lowers_its_rollout_loss_on_a_seeded_run():
    """REINFORCE on a small budget: 30 epochs of 30 rollouts (about 2 s).

    Measured over seeds 0..5 with this problem (60 RBFs) and these settings: the mean loss
    of 100 fixed noise-free 5-step rollouts falls to 0.63, 0.83, 0.68, 0.74, 0.76, 0.76 of
    its start (asserted: < 0.85). The training batch loss (mean of the last 5 epochs over
    the first 5) goes to 0.86, 0.89, 0.79, 0.92, 0.88, 1.11: asserted (< 0.95) only because
    seed 0 makes it deterministic. The one-step held-out loss is too noisy at this budget
    (0.91..1.20 of the nominal's) and is not asserted; the default budget (500 x 50) takes
    it to about 0.7.
    """
    problem = build_problem(load_config(overrides=["basis=rbf", "basis.num_functions=60"]))
    config = ReinforceConfig(epochs=30, rollouts_per_epoch=30, learning_rate=0.03, sigma=3.0)
    learner = Reinforce(problem, config, seed=0)
    start = learner.theta.copy()
    history = learner.learn()

    rollout_loss = fixed_rollout_loss(problem)

    assert rollout_loss(learner.theta) < 0.85 * rollout_loss(start)
    batch_losses = [row["batch_loss"] for row in history]
    assert np.mean(batch_losses[-5:]) < 0.95 * np.mean(batch_losses[:5])
    assert all(row["sigma"] == 3.0 and np.isfinite(row["grad_norm"]) for row in history)


# The scored steps ------------------------------------------------------------------------


def _small_batch():
    """Two rollouts of three steps (n = 2, q = 1): the first scored at steps 0, 1, the
    second at step 0 only (a divergence's penalised step)."""
    batch = RolloutBatch.empty(2, 3, 2, 1)
    batch.x[:] = np.arange(16.0).reshape(2, 4, 2)
    batch.v[:] = np.arange(6.0).reshape(2, 3, 1)
    batch.u_hat[:] = 10 + np.arange(6.0).reshape(2, 3, 1)
    batch.u[:] = batch.u_hat + 0.5
    batch.loss[:] = [[1.0, 2.0, 9.0], [6.0, 9.0, 9.0]]
    batch.scored[:] = [[True, True, False], [True, False, False]]
    return batch


def test_scored_steps_are_the_scored_rows_with_per_step_advantages():
    steps = _small_batch().scored_steps()
    assert len(steps) == 3
    np.testing.assert_array_equal(steps.x, [[0.0, 1.0], [2.0, 3.0], [8.0, 9.0]])
    np.testing.assert_array_equal(steps.v[:, 0], [0.0, 1.0, 3.0])
    np.testing.assert_array_equal(steps.loss, [1.0, 2.0, 6.0])
    np.testing.assert_array_equal(steps.exploration, np.full((3, 1), 0.5))
    # The reward -l_k minus its mean over the scored steps (mean loss 3).
    np.testing.assert_array_equal(steps.advantages(normalize=False), [2.0, 1.0, -3.0])
    normalized = steps.advantages(normalize=True)
    assert np.mean(normalized) == pytest.approx(0.0, abs=1e-15)
    assert np.std(normalized) == pytest.approx(1.0, rel=1e-9)


def test_finite_prefix_steps_end_each_rollout_at_its_first_unusable_step():
    batch = _small_batch()
    batch.scored[0, 2] = True
    batch.u_hat[0, 1] = math.nan  # rollout 0: step 1 unusable, so step 2 is dropped too
    steps = batch.scored_steps(finite_prefix=True)
    np.testing.assert_array_equal(steps.mask, [[True, False, False], [True, False, False]])
    np.testing.assert_array_equal(steps.loss, [1.0, 6.0])
    assert len(batch.scored_steps()) == 4  # without it: every scored step


# Determinism -----------------------------------------------------------------------------


@pytest.mark.parametrize("name", LEARNERS)
def test_the_same_seed_gives_identical_numbers_and_another_seed_differs(problem, name):
    first, second, other = make(problem, name, 7), make(problem, name, 7), make(problem, name, 8)
    for learner in (first, second, other):
        learner.learn(2)
    np.testing.assert_array_equal(first.theta, second.theta)
    assert without_wall_time(first.history) == without_wall_time(second.history)
    assert set(WALL_TIME_FIELDS) <= set(first.history[0])
    assert not np.array_equal(first.theta, other.theta)
    assert without_wall_time(first.history) != without_wall_time(other.history)


# Checkpoints -----------------------------------------------------------------------------


@pytest.mark.parametrize("name", LEARNERS)
def test_checkpoint_round_trip_restores_every_piece_of_state(problem, name, tmp_path):
    learner = make(problem, name, seed=3)
    learner.learn(2)
    path = tmp_path / "checkpoint.pt"
    learner.save(path)
    fresh = make(problem, name, seed=99)  # a different seed: everything must come from the file
    fresh.load(path)
    np.testing.assert_array_equal(fresh.theta, learner.theta)
    assert fresh.epoch == learner.epoch == 2
    assert fresh.rng.bit_generator.state == learner.rng.bit_generator.state
    assert fresh.history == learner.history
    assert_same_state(fresh.state_dict(), learner.state_dict())
    if name == "reinforce":
        assert_same_state(fresh.optimizer.state_dict(), learner.optimizer.state_dict())
        assert fresh.optimizer.state_dict()["state"], "Adam has moments after two steps"
    else:
        assert fresh.num_transitions == learner.num_transitions == 2 * 20 * 5
        assert fresh.ridge == learner.ridge
    # And the two generators go on to draw the same numbers.
    np.testing.assert_array_equal(fresh.rng.standard_normal(5), learner.rng.standard_normal(5))


def test_the_checkpoint_file_holds_plain_data_only(problem, tmp_path):
    learner = make(problem, "reinforce")
    learner.learn(1)
    learner.save(tmp_path / "c.pt")
    state = torch.load(tmp_path / "c.pt", weights_only=True)
    assert state["format"] == FORMAT and state["learner"] == "reinforce" and state["epoch"] == 1
    assert not list(tmp_path.glob(".*.tmp")), "the atomic write leaves no temporary file"


def _stop_after(k):
    def callback(learner, metrics):
        return learner.epoch < k

    return callback


@pytest.mark.parametrize("name", LEARNERS)
def test_a_callback_returning_false_stops_and_checkpoints(problem, name, tmp_path):
    learner = make(problem, name, epochs=4)
    path = tmp_path / "c.pt"
    learner.learn(callback=_stop_after(2), checkpoint_path=path, checkpoint_every=10)
    assert learner.epoch == 2 and len(learner.history) == 2
    assert load_checkpoint(path)["epoch"] == 2


def _interrupted_then_resumed(problem, name, tmp_path, stop="callback", n=4, k=2):
    full = make(problem, name, seed=5, epochs=n)
    full.learn()
    path = tmp_path / "checkpoint.pt"
    interrupted = make(problem, name, seed=5, epochs=n)
    if stop == "callback":
        interrupted.learn(callback=_stop_after(k), checkpoint_path=path)
    else:
        interrupted.learn(k, checkpoint_path=path)
    assert interrupted.epoch == k
    resumed = make(problem, name, seed=5, epochs=n)
    resumed.load(path)
    assert resumed.epoch == k
    resumed.learn()
    assert resumed.epoch == full.epoch == n
    return full, resumed


@pytest.mark.parametrize("stop", ["callback", "learn(k)"])
@pytest.mark.parametrize("name", [*LEARNERS, "natural-gradient"])
def test_a_resumed_run_gives_exactly_the_uninterrupted_theta(problem, name, stop, tmp_path):
    # Regression: the rollout worker once carried the integrator's step size from one
    # rollout to the next, so a resumed learner (a fresh worker) was off by 1e-8..4e-5.
    full, resumed = _interrupted_then_resumed(problem, name, tmp_path, stop)
    np.testing.assert_array_equal(resumed.theta, full.theta)
    assert without_wall_time(resumed.history) == without_wall_time(full.history)
    if name == "reinforce":
        assert_same_state(resumed.optimizer.state_dict(), full.optimizer.state_dict())
    if name == "natural-gradient":  # the running Fisher average comes back too
        np.testing.assert_array_equal(resumed._gram, full._gram)
    assert resumed.rng.bit_generator.state == full.rng.bit_generator.state


def _write_evil_pickle(path, marker, use_torch: bool):
    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    payload = {"format": FORMAT, "learner": "reinforce", "evil": Evil()}
    if use_torch:
        torch.save(payload, path)
    else:
        path.write_bytes(pickle.dumps(payload, protocol=2))


@pytest.mark.parametrize("kind", ["random-bytes", "truncated", "empty", "pickle", "torch-pickle"])
def test_corrupt_or_malicious_checkpoints_raise_value_error(problem, tmp_path, kind):
    path = tmp_path / "checkpoint.pt"
    marker = tmp_path / "MARKER"
    if kind == "random-bytes":
        path.write_bytes(np.random.default_rng(0).bytes(4096))
    elif kind == "truncated":
        learner = make(problem, "reinforce")
        learner.learn(1)
        learner.save(path)
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    elif kind == "empty":
        path.write_bytes(b"")
    else:
        _write_evil_pickle(path, marker, use_torch=kind == "torch-pickle")
    learner = make(problem, "reinforce")
    with pytest.raises(ValueError, match="checkpoint"):
        learner.load(path)
    assert not marker.exists(), "loading the checkpoint executed code"
    assert learner.epoch == 0 and not learner.history


def test_a_plain_pickle_would_have_run_the_payload(tmp_path):
    """Guards the test above: the payload is live when unpickled without restrictions."""
    marker = tmp_path / "MARKER"
    _write_evil_pickle(tmp_path / "evil.pkl", marker, use_torch=False)
    pickle.load(io.BytesIO((tmp_path / "evil.pkl").read_bytes()))  # unrestricted, on purpose
    assert marker.exists()


def test_files_that_are_not_fbl_checkpoints_raise_value_error(problem, tmp_path):
    learner = make(problem, "reinforce")
    torch.save({"theta": torch.zeros(3)}, tmp_path / "foreign.pt")
    with pytest.raises(ValueError, match="not an fbl-drake checkpoint"):
        learner.load(tmp_path / "foreign.pt")
    torch.save([1, 2, 3], tmp_path / "list.pt")
    with pytest.raises(ValueError, match="not an fbl-drake checkpoint"):
        learner.load(tmp_path / "list.pt")
    save_checkpoint(tmp_path / "partial.pt", {"learner": "reinforce", "epoch": 1})
    with pytest.raises(ValueError, match="missing or has malformed fields"):
        learner.load(tmp_path / "partial.pt")
    with pytest.raises(FileNotFoundError):
        learner.load(tmp_path / "absent.pt")


def test_a_checkpoint_with_the_wrong_theta_size_raises_value_error(problem, tmp_path):
    learner = make(problem, "reinforce")
    state = learner.state_dict()
    state["theta"] = torch.zeros(3, dtype=torch.float64)
    save_checkpoint(tmp_path / "c.pt", state)
    with pytest.raises(ValueError, match="theta"):
        make(problem, "reinforce").load(tmp_path / "c.pt")


@pytest.mark.parametrize(("saved", "loaded"), [LEARNERS, LEARNERS[::-1]])
def test_a_checkpoint_of_the_other_learner_raises_value_error(problem, tmp_path, saved, loaded):
    source = make(problem, saved)
    source.learn(1)
    source.save(tmp_path / "c.pt")
    target = make(problem, loaded)
    with pytest.raises(ValueError, match=f"{saved!r}.*{loaded!r}"):
        target.load(tmp_path / "c.pt")
    assert target.epoch == 0


# Settings --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("config", "learner", "settings", "named"),
    [
        (ReinforceConfig, Reinforce, {"sigma": 0.0}, "learner.sigma"),
        (ReinforceConfig, Reinforce, {"sigma_final": -1.0}, "learner.sigma_final"),
        (ReinforceConfig, Reinforce, {"learning_rate": float("nan")}, "learner.learning_rate"),
        (ReinforceConfig, Reinforce, {"optimizer": "rmsprop"}, "learner.optimizer"),
        (ReinforceConfig, Reinforce, {"sigma_schedule": "cosine"}, "learner.sigma_schedule"),
        (ReinforceConfig, Reinforce, {"epochs": 0}, "learner.epochs"),
        (ReinforceConfig, Reinforce, {"rollouts_per_epoch": 0}, "learner.rollouts_per_epoch"),
        (LeastSquaresConfig, LeastSquares, {"holdout_fraction": 1.5}, "learner.holdout_fraction"),
        (LeastSquaresConfig, LeastSquares, {"holdout_fraction": 0.0}, "learner.holdout_fraction"),
        (LeastSquaresConfig, LeastSquares, {"rounds": 0}, "learner.rounds"),
        (LeastSquaresConfig, LeastSquares, {"rollouts_per_round": 0}, "learner.rollouts_per_round"),
        (LeastSquaresConfig, LeastSquares, {"noise_std": -0.1}, "learner.noise_std"),
        (LeastSquaresConfig, LeastSquares, {"ridge_min": 1.0, "ridge_max": 0.1}, "ridge"),
    ],
)
def test_bad_settings_fail_at_construction(problem, config, learner, settings, named):
    with pytest.raises(ValueError, match=named):
        config(**settings).validate()
    with pytest.raises(ValueError, match=named):
        learner(problem, config(**settings))


def test_checkpoint_every_below_one_raises(problem):
    with pytest.raises(ValueError, match="checkpoint_every"):
        make(problem, "reinforce").learn(1, checkpoint_every=0)


class TanhGain(Parameterization):
    """Delta u = tanh(theta) * v: a correction that is not linear in theta."""

    is_linear = False

    def __init__(self, num_states: int, num_inputs: int):
        self.num_states, self.num_inputs, self.num_parameters = num_states, num_inputs, num_inputs

    def initial_parameters(self):
        return np.zeros(self.num_parameters)

    def correction(self, theta, x, v):
        return np.tanh(theta) * np.asarray(v)

    def correction_torch(self, theta, x, v):
        return torch.tanh(theta) * v


def test_least_squares_rejects_a_correction_not_linear_in_theta(problem):
    nonlinear = LinearizationProblem(
        problem.factory,
        problem.nominal_scale,
        problem.reference.dt,
        problem.num_steps,
        TanhGain(problem.factory.num_states, problem.num_inputs),
    )
    with pytest.raises(ValueError, match="linear in theta"):
        LeastSquares(nonlinear, LeastSquaresConfig())
    # REINFORCE needs only gradients, so it takes the same problem and runs an epoch.
    learner = Reinforce(nonlinear, ReinforceConfig(epochs=1, rollouts_per_epoch=4))
    learner.learn()
    assert learner.epoch == 1 and np.all(np.isfinite(learner.theta))


def test_sigma_schedules_have_the_documented_end_points():
    for schedule in ("constant", "linear", "exponential"):
        config = ReinforceConfig(sigma=2.0, sigma_final=0.5, sigma_schedule=schedule)
        config.validate()
        end = 2.0 if schedule == "constant" else 0.5
        assert sigma_at(config, 0, 11) == pytest.approx(2.0)
        assert sigma_at(config, 10, 11) == pytest.approx(end)
        assert sigma_at(config, 50, 11) == pytest.approx(end)  # held after the last epoch
    linear = ReinforceConfig(sigma=2.0, sigma_final=0.5, sigma_schedule="linear")
    exponential = ReinforceConfig(sigma=2.0, sigma_final=0.5, sigma_schedule="exponential")
    assert sigma_at(linear, 5, 11) == pytest.approx(1.25)
    assert sigma_at(exponential, 5, 11) == pytest.approx(1.0)  # the geometric mean
    assert sigma_at(linear, 0, 1) == pytest.approx(2.0)  # a one-epoch run uses sigma


def test_reinforce_updates_on_one_torch_thread_and_restores_the_setting(problem, monkeypatch):
    # OpenMP's waiting threads made the update 15x slower right after a collection on a
    # busy 2-core machine; the update runs on one thread, whatever the process's setting,
    # and leaves that setting as it found it.
    learner = make(problem, "reinforce")
    batch = learner.collect_rollouts()
    seen, original = [], torch.optim.Adam.step

    def step(self, *args, **kwargs):
        seen.append(torch.get_num_threads())
        return original(self, *args, **kwargs)

    monkeypatch.setattr(torch.optim.Adam, "step", step)
    before, thetas = torch.get_num_threads(), []
    try:
        for threads in (2, 1):
            torch.set_num_threads(threads)
            learner.theta = np.zeros_like(learner.theta)
            learner.optimizer = learner._make_optimizer()
            learner.update(batch)
            thetas.append(learner.theta.copy())
            assert torch.get_num_threads() == threads
    finally:
        torch.set_num_threads(before)
    assert seen == [1, 1]
    np.testing.assert_array_equal(thetas[0], thetas[1])


def test_antithetic_requests_mirror_the_first_half_with_the_noise_negated(problem):
    rng = np.random.default_rng(0)
    box = problem.state_box
    requests = RolloutRequests.sample(rng, box, 6, 4, 2, 0.5, antithetic=True)
    np.testing.assert_array_equal(requests.x0[:3], requests.x0[3:])
    np.testing.assert_array_equal(requests.v[:3], requests.v[3:])
    np.testing.assert_array_equal(requests.w[:3], -requests.w[3:])
    assert np.any(requests.w != 0)
    with pytest.raises(ValueError, match="pairs: got 5 rollouts"):
        RolloutRequests.sample(rng, box, 5, 4, 2, 0.5, antithetic=True)
    with pytest.raises(ValueError, match="rollouts_per_epoch must be even"):
        Reinforce(problem, ReinforceConfig(rollouts_per_epoch=7, antithetic=True))


def test_antithetic_advantages_credit_each_step_against_its_pair(problem):
    learner = Reinforce(problem, ReinforceConfig(epochs=1, rollouts_per_epoch=4, antithetic=True))
    steps = learner.collect_rollouts().scored_steps()
    raw = steps.advantages(normalize=False, antithetic=True)
    loss = np.full(steps.mask.shape, np.nan)
    loss[steps.mask] = steps.loss
    # (l_mirror - l) / 2 at every step whose mirror was scored (all of them here).
    expected = 0.5 * (np.concatenate([loss[2:], loss[:2]]) - loss)
    np.testing.assert_allclose(raw, expected[steps.mask], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(raw[: len(raw) // 2], -raw[len(raw) // 2 :], atol=1e-15)
