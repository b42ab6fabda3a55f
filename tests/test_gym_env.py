"""The Gymnasium adapter: Gymnasium's checker, the same losses as the training diagram,
seeded resets, divergence, and a few Stable-Baselines3 PPO steps (the ``gym`` extra)."""

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium", reason="the gym extra is not installed")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from fbl_drake.envs import LinearizationEnv  # noqa: E402
from fbl_drake.learning.rollout_requests import RolloutRequests  # noqa: E402

SCALE = 2.0


PROBLEM_OVERRIDES = []


@pytest.fixture
def env(problem):
    return LinearizationEnv(problem, action_scale=SCALE)


def run_episode(env, seed: int, actions: np.ndarray):
    obs, info = env.reset(seed=seed)
    observations, rewards, ends = [obs], [], []
    for a in actions:
        obs, reward, terminated, truncated, step_info = env.step(a)
        observations.append(obs)
        rewards.append(reward)
        ends.append((terminated, truncated))
    return info, np.array(observations), np.array(rewards), ends


def test_gymnasium_checker_passes(env):
    check_env(env, skip_render_check=True)


@pytest.mark.parametrize("scale", [SCALE, (3.0, 0.5)], ids=["one", "per-input"])
def test_an_episode_scores_what_the_training_diagram_logs(problem, scale):
    env = LinearizationEnv(problem, action_scale=scale)
    actions = np.random.default_rng(0).uniform(-1, 1, (problem.num_steps, 2)).astype(np.float32)
    info, observations, rewards, ends = run_episode(env, 3, actions)
    assert ends == [(False, False)] * (problem.num_steps - 1) + [(False, True)]
    # The nominal diagram with noise w = Delta u gives the same losses and states (the
    # env's blocks are the Python forms: bit for bit with those).
    w = np.asarray(scale) * actions.astype(float)
    requests = RolloutRequests(info["x0"][None], info["v"][None], w[None])
    batch = problem.make_worker("nominal", blocks="python").collect(None, requests)
    np.testing.assert_array_equal(-rewards, batch.loss[0])
    np.testing.assert_array_equal(observations[:, :4], batch.x[0].astype(np.float32))
    np.testing.assert_array_equal(observations[:-1, 4:], info["v"].astype(np.float32))
    np.testing.assert_array_equal(observations[-1, 4:], 0.0)


def test_full_input_actions_apply_u(problem):
    env = LinearizationEnv(problem, action="input", action_scale=50.0)
    obs, info = env.reset(seed=1)
    u_m = problem.make_controller("nominal").CalcControl(info["x0"], info["v"][0])
    _, reward, *_ = env.step((u_m / 50.0).astype(np.float32))
    zero = RolloutRequests(info["x0"][None], info["v"][None, :1], np.zeros((1, 1, 2)))
    nominal = problem.make_worker("nominal").collect(None, zero)
    # u = u_m up to the action's float32 rounding.
    assert -reward == pytest.approx(nominal.loss[0, 0], rel=1e-3)


def test_resets_are_seeded(env):
    first, info = env.reset(seed=7)
    again, info_again = env.reset(seed=7)
    other, _ = env.reset(seed=8)
    np.testing.assert_array_equal(first, again)
    np.testing.assert_array_equal(info["v"], info_again["v"])
    assert not np.array_equal(first, other)


def test_a_diverging_episode_terminates_with_the_penalty(problem):
    env = LinearizationEnv(problem, action_scale=1e3, state_bound=5.0)
    env.reset(seed=0)
    for _ in range(problem.num_steps):
        _, reward, terminated, truncated, info = env.step(np.ones(2, np.float32))
        if terminated:
            break
    assert terminated and not truncated and info["diverged"]
    assert reward == -problem.divergence_penalty
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2, np.float32))


def test_bad_settings_raise(problem):
    with pytest.raises(ValueError, match="action"):
        LinearizationEnv(problem, action="torque")
    with pytest.raises(ValueError, match="action_scale"):
        LinearizationEnv(problem, action_scale=0.0)
    with pytest.raises(ValueError, match="action_scale has 3 entries; expected 1 or one"):
        LinearizationEnv(problem, action_scale=(1.0, 2.0, 3.0))


def test_a_few_sb3_ppo_steps_run(env):
    sb3 = pytest.importorskip("stable_baselines3", reason="the gym extra is not installed")
    from stable_baselines3.common.logger import Logger

    model = sb3.PPO("MlpPolicy", env, n_steps=40, batch_size=20, n_epochs=1, seed=0, device="cpu")
    model.set_logger(Logger(folder=None, output_formats=[]))  # no /tmp/SB3-<date> folder
    model.learn(total_timesteps=80)
    action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
    assert action.shape == (2,) and np.all(np.abs(action) <= 1.0)
