"""PPO: its loss pieces against hand computations, the policy mean at every pass, learning
sanity on the double pendulum, determinism, checkpoints and resume, bad settings."""

import contextlib
import dataclasses
import io
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from batch_helpers import fixed_rollout_loss
from state_helpers import assert_same_state

from fbl_drake.checks import ConfigError
from fbl_drake.cli import main
from fbl_drake.experiments.config import LEARNERS, EvaluationConfig, load_config
from fbl_drake.experiments.evaluation import Evaluator
from fbl_drake.experiments.train_job import build_problem, make_learner
from fbl_drake.learning.checkpoint import load_checkpoint
from fbl_drake.learning.ppo import (
    PPO,
    PPOConfig,
    clipped_surrogate_loss,
    gaussian_entropy,
    gaussian_log_prob,
    generalized_advantages,
    minibatches,
    normalised,
    value_loss,
)
from fbl_drake.learning.reinforce import sigma_at

WALL_TIME_FIELDS = ("time_simulation_s", "time_update_s")
SMALL = {"epochs": 3, "rollouts_per_epoch": 8, "minibatch_size": 16, "optimisation_epochs": 3}


def without_wall_time(history):
    return [{k: v for k, v in row.items() if k not in WALL_TIME_FIELDS} for row in history]


PROBLEM_OVERRIDES = ["basis=mlp", "basis.hidden_sizes=[16, 16]"]


def make(problem, seed=0, **settings):
    return PPO(problem, PPOConfig(**{**SMALL, **settings}), seed=seed)


# The loss pieces on fixed tensors ------------------------------------------------------------


def test_gae_with_discount_zero_is_reward_minus_value():
    rewards = np.array([[1.0, 2.0, 3.0]])
    values = np.array([[0.5, 1.0, 1.5]])
    alive = np.ones((1, 3), bool)
    advantages, returns = generalized_advantages(rewards, values, alive, 0.0, 0.95)
    np.testing.assert_allclose(advantages, [[0.5, 1.0, 1.5]], rtol=1e-15)
    np.testing.assert_allclose(returns, rewards, rtol=1e-15)


def test_gae_with_discount_and_a_termination_matches_a_hand_computation():
    """gamma 0.9, lambda 0.95 (gamma lambda = 0.855). Rollout 0 runs its 3 steps to the
    horizon; rollout 1 diverges at step 1 (its penalised step), step 2 never happens."""
    nan = math.nan
    rewards = np.array([[1.0, 2.0, 3.0], [-1.0, -100.0, nan]])
    values = np.array([[0.5, 1.0, 1.5], [0.2, 0.4, nan]])
    alive = np.array([[True, True, True], [True, True, False]])
    advantages, returns = generalized_advantages(rewards, values, alive, 0.9, 0.95)
    # Rollout 0: delta_2 = 3 - 1.5 = 1.5 (nothing after the horizon);
    # delta_1 = 2 + 0.9 * 1.5 - 1 = 2.35, A_1 = 2.35 + 0.855 * 1.5 = 3.6325;
    # delta_0 = 1 + 0.9 * 1 - 0.5 = 1.4, A_0 = 1.4 + 0.855 * 3.6325 = 4.5057875.
    # Rollout 1: delta_1 = -100 - 0.4 = -100.4 (terminal);
    # delta_0 = -1 + 0.9 * 0.4 - 0.2 = -0.84, A_0 = -0.84 + 0.855 * -100.4 = -86.682.
    np.testing.assert_allclose(
        advantages, [[4.5057875, 3.6325, 1.5], [-86.682, -100.4, 0.0]], rtol=1e-13
    )
    np.testing.assert_allclose(
        returns, [[5.0057875, 4.6325, 3.0], [-86.482, -100.0, 0.0]], rtol=1e-13
    )


def test_normalised_advantages_have_zero_mean_and_unit_std():
    a = normalised(np.array([1.0, 2.0, 3.0, 4.0]))
    np.testing.assert_allclose(a, np.array([-1.5, -0.5, 0.5, 1.5]) / math.sqrt(1.25), rtol=1e-7)
    assert normalised(np.array([3.0])) == pytest.approx([0.0])


def test_minibatches_shuffle_each_pass_from_the_generator_and_draw_no_more_when_stopped():
    rng, twin = np.random.default_rng(3), np.random.default_rng(3)
    indices = list(minibatches(rng, 10, 4, 2))
    assert [len(index) for index in indices] == [4, 4, 2, 4, 4, 2]
    for first in (0, 3):  # each pass is one permutation, drawn in turn
        np.testing.assert_array_equal(torch.cat(indices[first : first + 3]), twin.permutation(10))
    assert rng.bit_generator.state == twin.bit_generator.state
    rng, twin = np.random.default_rng(3), np.random.default_rng(3)
    next(minibatches(rng, 10, 4, 2))  # an update stopped in its first pass
    twin.permutation(10)
    assert rng.bit_generator.state == twin.bit_generator.state


def test_clipped_surrogate_matches_a_hand_computation_and_its_gradient():
    # ratios 0.5, 1, 1.5, 1.5; advantages 1, -1, 1, -1; epsilon 0.2:
    # min(0.5, 0.8) = 0.5, min(-1, -1) = -1, min(1.5, 1.2) = 1.2, min(-1.5, -1.2) = -1.5.
    log_ratio = torch.log(torch.tensor([0.5, 1.0, 1.5, 1.5], dtype=torch.float64))
    log_ratio.requires_grad_(True)
    advantages = torch.tensor([1.0, -1.0, 1.0, -1.0], dtype=torch.float64)
    loss = clipped_surrogate_loss(log_ratio, advantages, 0.2)
    assert loss.item() == pytest.approx(-(0.5 - 1.0 + 1.2 - 1.5) / 4, rel=1e-14)
    loss.backward()
    # d/dlog_rho of -rho A / 4 where unclipped; the clipped third term gives none.
    np.testing.assert_allclose(log_ratio.grad.numpy(), [-0.125, 0.25, 0.0, 0.375], rtol=1e-14)


def test_value_loss_log_prob_and_entropy_match_hand_computations():
    assert float(value_loss(torch.tensor([1.0, 2.0]), torch.tensor([0.0, 4.0]))) == pytest.approx(
        2.5
    )
    u = torch.tensor([[1.0, 2.0]], dtype=torch.float64)
    log_std = torch.tensor([0.0, math.log(2.0)], dtype=torch.float64)
    expected = -0.5 * (1.0 + 1.0) - math.log(2.0) - math.log(2 * math.pi)
    assert float(gaussian_log_prob(u, torch.zeros_like(u), log_std)[0]) == pytest.approx(expected)
    assert float(gaussian_entropy(log_std)) == pytest.approx(
        math.log(2.0) + 1 + math.log(2 * math.pi)
    )


# The policy mean at logged steps ----------------------------------------------------------


def test_logged_mean_minus_behaviour_correction_is_the_nominal_law(problem):
    """û_new = û_logged - Δu_θb + Δu_θ equals the nominal law plus Δu_θ at any θ, so the
    ratio is right at every optimisation pass, not only the first."""
    learner = make(problem, seed=1, sigma=0.5)
    batch = learner.collect_rollouts()
    behaviour = learner.behaviour_theta
    metrics = learner.update(batch)
    # At the behaviour policy every ratio is 1: the surrogate of normalised advantages
    # starts at -mean(A) = 0 (a stale mean would make the ratios differ from 1).
    assert abs(metrics["policy_loss_start"]) < 1e-12
    assert metrics["policy_loss_end"] < -1e-3
    assert not np.array_equal(learner.theta, behaviour)
    param = problem.parameterization
    x, v = batch.x[:, :-1][batch.valid], batch.v[batch.valid]
    offset = batch.u_hat[batch.valid] - param.correction(behaviour, x, v)
    nominal = problem.make_controller("nominal")
    u_m = np.array([nominal.CalcControl(a, b) for a, b in zip(x, v, strict=True)])
    np.testing.assert_allclose(offset, u_m, rtol=1e-9, atol=1e-9)
    # ... so at the new theta the mean is the new policy's: nominal law plus its correction.
    np.testing.assert_allclose(
        offset + param.correction(learner.theta, x, v),
        u_m + param.correction(learner.theta, x, v),
        rtol=1e-9,
        atol=1e-9,
    )


def test_a_batch_with_divergences_and_nan_beyond_them_updates_finitely(problem):
    learner = make(problem, seed=2)
    good = learner.collect_rollouts()
    R, N = good.loss.shape
    batch = dataclasses.replace(
        good,
        x=good.x.copy(),
        u=good.u.copy(),
        u_hat=good.u_hat.copy(),
        loss=good.loss.copy(),
        valid=good.valid.copy(),
        scored=good.scored.copy(),
        diverged=good.diverged.copy(),
    )
    # Rollout 0 diverges at step 2 (scored with the penalty), rollout 1 fails at once.
    batch.valid[0, 2:], batch.scored[0, 3:], batch.loss[0, 2], batch.diverged[0] = (
        False, False, 100.0, True,
    )  # fmt: skip
    batch.x[0, 3:], batch.u[0, 3:], batch.u_hat[0, 3:], batch.loss[0, 3:] = (math.nan,) * 4
    batch.valid[1], batch.scored[1, 1:], batch.diverged[1] = False, False, True
    batch.x[1], batch.u[1], batch.u_hat[1], batch.loss[1, 0] = math.nan, math.nan, math.nan, 100.0
    metrics = learner.update(batch)
    assert np.all(np.isfinite(learner.theta))
    assert all(np.isfinite(value) for value in metrics.values())
    assert R * N > int(batch.scored.sum()) > 0


# Learning sanity ----------------------------------------------------------------------------


def test_ppo_lowers_the_loss_on_a_seeded_run(problem):
    """20 epochs of 30 rollouts on the double pendulum with a 2 x 16 MLP (about 4 s).

    Measured over seeds 0..5 with these settings: the mean loss of 100 fixed noise-free
    5-step rollouts falls to 0.37, 0.35, 0.35, 0.35, 0.36, 0.37 of its start (asserted:
    < 0.5); the held-out one-step loss to 0.61, 0.61, 0.62, 0.63, 0.59, 0.65 of the
    nominal's (asserted: < 0.75); the batch loss of the last 5 epochs to 0.51, 0.54, 0.50,
    0.51, 0.52, 0.47 of the first 5 (asserted: < 0.7); every update lowered its clipped
    surrogate.
    """
    learner = make(
        problem, seed=0, epochs=20, rollouts_per_epoch=30, minibatch_size=50,
        optimisation_epochs=5, learning_rate=1e-3,
    )  # fmt: skip
    start = learner.theta.copy()
    history = learner.learn()
    rollout_loss = fixed_rollout_loss(problem)

    assert rollout_loss(learner.theta) < 0.5 * rollout_loss(start)
    heldout = Evaluator(problem, EvaluationConfig(num_samples=300)).evaluate(learner.theta)
    assert heldout.normalised < 0.75
    batch_losses = [row["batch_loss"] for row in history]
    assert np.mean(batch_losses[-5:]) < 0.7 * np.mean(batch_losses[:5])
    assert all(row["policy_loss_end"] < row["policy_loss_start"] for row in history)
    assert all(np.isfinite(row["grad_norm"]) and row["sigma"] > 0 for row in history)


def test_a_float32_update_runs_in_float32_and_learns_as_the_float64_one(problem):
    """The same seeded run in both dtypes: the float32 update's tensors are float32, theta
    comes back float64 (rounded to float32) and finite, and after 6 epochs the held-out
    loss is that of the float64 run within 0.1 % (measured: 4e-9 relative, 0.962 of the
    nominal's for both, from 1.002 at the start; the batches differ from the second epoch
    on, as theta does at float32's round-off)."""
    settings = dict(epochs=6, rollouts_per_epoch=20, minibatch_size=50, learning_rate=1e-3)
    runs = {
        dtype: make(problem, seed=4, dtype=dtype, **settings) for dtype in ("float64", "float32")
    }
    for learner in runs.values():
        learner.learn()
    single = runs["float32"]
    assert single.actor_critic.theta.dtype == torch.float32
    assert single.actor_critic.log_std.dtype == torch.float32
    assert single.theta.dtype == np.float64 and np.all(np.isfinite(single.theta))
    np.testing.assert_array_equal(single.theta, single.theta.astype(np.float32))
    assert single.sigma().dtype == np.float64
    assert runs["float64"].actor_critic.theta.dtype == torch.float64
    evaluator = Evaluator(problem, EvaluationConfig(num_samples=300))
    losses = {k: evaluator.evaluate(lr.theta).normalised for k, lr in runs.items()}
    assert np.isfinite(losses["float32"])
    assert losses["float32"] == pytest.approx(losses["float64"], rel=1e-3)
    start = evaluator.evaluate(make(problem, seed=4, **settings).theta).normalised
    assert losses["float32"] < start and losses["float64"] < start


def test_a_float32_checkpoint_resumes_to_the_uninterrupted_numbers(problem, tmp_path):
    uninterrupted = make(problem, seed=2, dtype="float32")
    uninterrupted.learn()
    first = make(problem, seed=2, dtype="float32")
    first.learn(2)
    first.save(tmp_path / "ppo.pt")
    resumed = make(problem, seed=2, dtype="float32")
    resumed.load(tmp_path / "ppo.pt")
    resumed.learn()
    np.testing.assert_array_equal(resumed.theta, uninterrupted.theta)
    assert resumed.actor_critic.log_std.dtype == torch.float32


# Sigma ---------------------------------------------------------------------------------------


def test_a_learned_sigma_moves_and_drives_the_exploration(problem):
    learner = make(problem, seed=3, sigma=2.0, learning_rate=0.01)
    np.testing.assert_allclose(learner.noise_std(), [2.0, 2.0])
    learner.learn(2)
    sigma = learner.noise_std()
    assert sigma.shape == (2,) and not np.allclose(sigma, 2.0)
    learner.collect_rollouts()
    np.testing.assert_array_equal(learner.behaviour_noise_std, sigma)


def test_a_scheduled_sigma_follows_the_shared_schedule(problem):
    learner = make(problem, seed=3, sigma=2.0, sigma_final=0.5, sigma_schedule="linear", epochs=3)
    for epoch in range(3):
        expected = sigma_at(learner.config, epoch, 3)
        np.testing.assert_allclose(learner.noise_std(), [expected, expected])
        learner.learn(epoch + 1)
        assert learner.history[-1]["sigma"] == pytest.approx(expected)
    assert not learner.actor_critic.log_std.requires_grad


def test_a_scheduled_learning_rate_reaches_both_optimisers(problem):
    learner = make(
        problem,
        seed=3,
        learning_rate=2e-3,
        learning_rate_final=5e-4,
        learning_rate_schedule="linear",
        value_learning_rate=4e-3,
        epochs=3,
    )
    for epoch, expected in enumerate((2e-3, 1.25e-3, 5e-4)):
        learner.learn(epoch + 1)
        assert learner.history[-1]["learning_rate"] == pytest.approx(expected)
        policy_lr = learner.actor_critic.policy_optimizer.param_groups[0]["lr"]
        value_lr = learner.actor_critic.value_optimizer.param_groups[0]["lr"]
        assert policy_lr == pytest.approx(expected)
        assert value_lr == pytest.approx(2 * expected)  # the configured 2:1 ratio kept


def test_a_constant_learning_rate_is_the_configured_one(problem):
    learner = make(problem, seed=3, learning_rate=2e-3, learning_rate_final=5e-4, epochs=2)
    learner.learn()
    assert [h["learning_rate"] for h in learner.history] == [2e-3, 2e-3]


def test_target_kl_stops_the_update_at_the_first_minibatch_beyond_it(problem):
    # The first minibatch is scored at the behaviour policy itself (KL 0) and always steps;
    # a tiny target stops at the next one, no target runs every pass.
    stopped = make(problem, seed=3, target_kl=1e-12, epochs=1)
    stopped.learn()
    assert stopped.history[-1]["optimiser_steps"] == 1
    assert stopped.history[-1]["kl_stopped"] == 1
    free = make(problem, seed=3, epochs=1)
    free.learn()
    transitions = free.history[-1]["transitions"]
    per_pass = math.ceil(transitions / SMALL["minibatch_size"])
    assert free.history[-1]["optimiser_steps"] == SMALL["optimisation_epochs"] * per_pass
    assert free.history[-1]["kl_stopped"] == 0
    assert not np.array_equal(stopped.theta, free.theta)


# Determinism, checkpoints, resume -----------------------------------------------------------


def test_the_same_seed_gives_identical_numbers_and_another_seed_differs(problem):
    first, second, other = make(problem, 7), make(problem, 7), make(problem, 8)
    for learner in (first, second, other):
        learner.learn(2)
    np.testing.assert_array_equal(first.theta, second.theta)
    assert without_wall_time(first.history) == without_wall_time(second.history)
    assert not np.array_equal(first.theta, other.theta)


def test_checkpoint_round_trip_restores_every_piece_of_state(problem, tmp_path):
    learner = make(problem, seed=3)
    learner.learn(2)
    learner.save(tmp_path / "c.pt")
    fresh = make(problem, seed=99)
    fresh.load(tmp_path / "c.pt")
    assert_same_state(fresh.state_dict(), learner.state_dict())
    extra = load_checkpoint(tmp_path / "c.pt")["extra"]
    assert {"log_std", "value", "policy_optimizer", "value_optimizer"} <= set(extra)
    assert extra["policy_optimizer"]["state"] and extra["value_optimizer"]["state"]
    np.testing.assert_array_equal(fresh.noise_std(), learner.noise_std())


@pytest.mark.parametrize("stop_at", [1, 2])
def test_a_resumed_run_gives_exactly_the_uninterrupted_numbers(problem, tmp_path, stop_at):
    schedule = {"learning_rate_schedule": "linear", "learning_rate_final": 2e-4}
    full = make(problem, seed=5, epochs=3, **schedule)
    full.learn()
    path = tmp_path / "checkpoint.pt"
    interrupted = make(problem, seed=5, epochs=3, **schedule)
    interrupted.learn(callback=lambda lr, m: lr.epoch < stop_at, checkpoint_path=path)
    assert interrupted.epoch == stop_at
    resumed = make(problem, seed=5, epochs=3, **schedule)
    resumed.load(path)
    resumed.learn()
    np.testing.assert_array_equal(resumed.theta, full.theta)
    assert without_wall_time(resumed.history) == without_wall_time(full.history)
    assert_same_state(resumed.state_dict()["extra"], full.state_dict()["extra"])
    assert resumed.rng.bit_generator.state == full.rng.bit_generator.state


# Settings ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("settings", "named"),
    [
        ({"epochs": 0}, "learner.epochs"),
        ({"rollouts_per_epoch": 0}, "learner.rollouts_per_epoch"),
        ({"minibatch_size": 0}, "learner.minibatch_size"),
        ({"optimisation_epochs": 0}, "learner.optimisation_epochs"),
        ({"sigma": 0.0}, "learner.sigma"),
        ({"learning_rate": math.nan}, "learner.learning_rate"),
        ({"value_learning_rate": -1.0}, "learner.value_learning_rate"),
        ({"gamma": 1.5}, "learner.gamma"),
        ({"gae_lambda": -0.1}, "learner.gae_lambda"),
        ({"clip_range": 0.0}, "learner.clip_range"),
        ({"max_grad_norm": 0.0}, "learner.max_grad_norm"),
        ({"entropy_coefficient": -1.0}, "learner.entropy_coefficient"),
        ({"sigma_schedule": "cosine"}, "learner.sigma_schedule"),
        ({"learning_rate_final": 0.0}, "learner.learning_rate_final"),
        ({"target_kl": 0.0}, "learner.target_kl"),
        ({"target_kl": math.nan}, "learner.target_kl"),
        ({"learning_rate_schedule": "cosine"}, "learner.learning_rate_schedule"),
        ({"value_hidden_sizes": []}, "learner.value_hidden_sizes"),
        ({"dtype": "float16"}, "learner.dtype"),
        ({"dtype": 32}, "learner.dtype"),
    ],
)
def test_bad_ppo_settings_fail_at_construction(settings, named):
    with pytest.raises(ValueError, match=named):
        PPOConfig(**settings)
    config = PPOConfig()
    for key, value in settings.items():
        setattr(config, key, value)
    with pytest.raises(ValueError, match=named):
        config.validate()


def test_bad_ppo_overrides_name_the_setting():
    with pytest.raises(ValueError, match="ppo.clip_range"):
        load_config(overrides=["ppo.clip_range=2"])
    with pytest.raises(ValueError, match="ppo.gamma"):
        load_config(overrides=["learner=ppo", "ppo.gamma=-1"])
    # Written as settings of the tagged learner: the message names the key as written,
    # and writing it so is accepted.
    with pytest.raises(ConfigError, match=r"^learner\.clip_range must be in \(0, 1\)"):
        load_config(overrides=["learner=ppo", "learner.clip_range=2"])
    with pytest.raises(ConfigError, match=r"^learner\.gamma must be in \[0, 1\]"):
        load_config(overrides=["learner=ppo", "learner.gamma=-1"])
    assert load_config(overrides=["learner=ppo", "learner.gamma=0.5"]).learner.gamma == 0.5


def test_the_defaults_credit_each_step_and_follow_the_paper_budget():
    config = PPOConfig()
    assert config.gamma == 0.0
    assert (config.epochs, config.rollouts_per_epoch) == (2500, 50)
    assert config.sigma_schedule == "learned"


# The registry and the command line ------------------------------------------------------------


def test_the_registry_builds_every_learner_from_its_config_entry():
    config = load_config(overrides=["basis=mlp", "basis.hidden_sizes=[8]"])
    problem = build_problem(config)
    for name, entry in LEARNERS.items():
        assert entry.learner_class.name == name
        settings = entry.settings_class()
        assert hasattr(settings, entry.epochs_setting)
        if entry.learner_class.needs_linear_correction:
            # The base Learner refuses the MLP before it builds a worker, naming itself.
            with pytest.raises(ValueError, match=f"{name} needs a correction linear in theta"):
                make_learner(dataclasses.replace(config, learner=settings), problem)
            continue
        learner = make_learner(dataclasses.replace(config, learner=settings), problem)
        assert isinstance(learner, entry.learner_class)
    linear_only = {n for n, e in LEARNERS.items() if e.learner_class.needs_linear_correction}
    assert linear_only == {"least-squares", "natural-gradient"}
    assert LEARNERS["ppo"].learner_class is PPO


def test_train_ppo_on_the_command_line(tmp_path):
    output = tmp_path / "run"
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([
            "train", "double-pendulum", "--output", str(output), "--no-progress",
            "--no-render", "--learner", "ppo", "--epochs", "2",
            "-o", "basis=mlp", "-o", "basis.hidden_sizes=[16, 16]",
            "-o", "learner.rollouts_per_epoch=10", "-o", "evaluation.num_samples=50",
            "-o", "tracking.duration=1.0",
        ])  # fmt: skip
    assert code == 0, err.getvalue()
    stdout = out.getvalue()
    config = load_config(output / "config.yaml")
    assert (config.learner_name, config.learner.epochs) == ("ppo", 2)
    assert load_checkpoint(output / "checkpoint.pt")["learner"] == "ppo"
    rows = [json.loads(line) for line in (output / "metrics.jsonl").read_text().splitlines()]
    assert [row["epoch"] for row in rows] == [1, 2]
    figures = dict(line.split(": ", 1) for line in stdout.splitlines() if ": " in line)
    assert figures["transitions"] == str(2 * 10 * 5)
    assert float(figures["normalised_loss"]) > 0


@pytest.mark.slow  # a bench script's smoke run (a fresh interpreter)
def test_the_update_bench_runs_in_quick_mode(tmp_path):
    script = Path(__file__).resolve().parents[1] / "bench" / "ppo_update.py"
    result = subprocess.run(
        [sys.executable, str(script), "--quick"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    lines = [line for line in result.stdout.splitlines() if line.strip()]
    assert all(re.fullmatch(r"[a-z0-9_.]+: \S+", line) for line in lines), result.stdout
    figures = dict(line.split(": ") for line in lines)
    assert int(figures["ppo_update.transitions"]) == 50 * 25 - 2 * 12
    assert float(figures["ppo_update.ms_median"]) > 0
    assert float(figures["mlp_correction.numpy_us_per_call"]) > 0


def test_a_batch_without_a_usable_step_leaves_theta_and_reports_nan(problem):
    learner = make(problem, seed=4)
    batch = learner.collect_rollouts()
    batch.x[:] = math.nan  # as if every rollout failed before its first sample
    theta = learner.theta.copy()
    metrics = learner.update(batch)
    np.testing.assert_array_equal(learner.theta, theta)
    assert metrics["optimiser_steps"] == 0 and math.isnan(metrics["policy_loss"])
    good = make(problem, seed=4)
    assert set(metrics) == set(good.update(good.collect_rollouts()))
