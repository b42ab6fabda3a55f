"""Gymnasium ids: ``gymnasium.make("fbl_drake/DoublePendulum-v0")`` after ``import
fbl_drake.envs``, one id per plant family, each with its spec (the ``gym`` extra)."""

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium", reason="the gym extra is not installed")

from gymnasium.utils.env_checker import check_env  # noqa: E402

import fbl_drake.envs  # noqa: E402
from fbl_drake.checks import ConfigError  # noqa: E402
from fbl_drake.envs import LinearizationEnv, env_id, register_envs  # noqa: E402
from fbl_drake.envs.linearization_env import ONE_HOLD_EPISODE_STEPS  # noqa: E402
from fbl_drake.experiments.config import SYSTEMS, load_config  # noqa: E402
from fbl_drake.experiments.train_job import build_problem  # noqa: E402


def test_every_family_has_one_registered_id_with_its_spec():
    ids = {system: env_id(system) for system in SYSTEMS}
    assert ids["double-pendulum"] == "fbl_drake/DoublePendulum-v0"
    assert set(fbl_drake.envs.ENV_IDS) == set(ids.values())
    for system, name in ids.items():
        spec = gymnasium.spec(name)
        assert spec.namespace == "fbl_drake"
        assert spec.version == (1 if system in ("arm", "arm-hand") else 0)
        assert spec.kwargs == {"system": system}
        assert spec.entry_point == "fbl_drake.experiments.gym_envs:make_env"


def test_registering_again_keeps_the_ids():
    before = dict(gymnasium.registry)
    assert register_envs() == fbl_drake.envs.ENV_IDS
    assert dict(gymnasium.registry) == before


def test_a_made_env_is_the_family_s_default_problem():
    env = gymnasium.make("fbl_drake/DoublePendulum-v0", overrides=["num_steps=4"])
    assert env.spec.id == "fbl_drake/DoublePendulum-v0"
    assert isinstance(env.unwrapped, LinearizationEnv)
    direct = LinearizationEnv(build_problem(load_config(overrides=["num_steps=4"])))
    actions = np.random.default_rng(1).uniform(-1, 1, (4, 2)).astype(np.float32)
    episodes = []
    for e in (env, direct):
        obs, _ = e.reset(seed=5)
        episodes.append((obs, [e.step(a)[1] for a in actions]))
    np.testing.assert_array_equal(episodes[0][0], episodes[1][0])
    assert episodes[0][1] == episodes[1][1]
    assert env.unwrapped.problem.num_steps == 4


def test_options_reach_the_env_and_bad_ones_are_named():
    env = gymnasium.make("fbl_drake/DoublePendulum-v0", action="input", action_scale=3.0)
    assert env.unwrapped.action == "input"
    np.testing.assert_array_equal(env.unwrapped.action_scale, [3.0, 3.0])
    with pytest.raises(ValueError, match="num_stepz"):
        gymnasium.make("fbl_drake/DoublePendulum-v0", overrides=["num_stepz=4"])
    with pytest.raises(ValueError, match="KEY=VALUE"):
        gymnasium.make("fbl_drake/DoublePendulum-v0", overrides="num_steps=4")
    with pytest.raises(ValueError, match="no Gymnasium id for system 'pendulum'"):
        env_id("pendulum")


def test_an_id_with_its_module_imports_the_registration():
    env = gymnasium.make("fbl_drake.envs:fbl_drake/DoublePendulum-v0", overrides=["num_steps=2"])
    assert env.spec.id == "fbl_drake/DoublePendulum-v0"


@pytest.mark.parametrize("name", fbl_drake.envs.ENV_IDS)
def test_every_registered_id_passes_gymnasium_s_checker(name):
    env = gymnasium.make(name)
    check_env(env.unwrapped, skip_render_check=True)
    unwrapped = env.unwrapped
    if unwrapped.problem.num_steps == 1:  # the arm's families: several holds per episode
        assert unwrapped.episode_steps == ONE_HOLD_EPISODE_STEPS > 1
    else:
        assert unwrapped.episode_steps == unwrapped.problem.num_steps
    env.close()


def test_an_episode_of_a_one_hold_family_is_its_training_rollouts_strung_together():
    # The arm-hand's episode: five holds, each scored as the training diagram scores it.
    env = gymnasium.make("fbl_drake/ArmHand-v1").unwrapped
    assert env.problem.num_steps == 1  # its learners' rollouts stay one hold
    obs, info = env.reset(seed=2)
    assert info["v"].shape == (ONE_HOLD_EPISODE_STEPS, 3)
    ends = [env.step(np.zeros(7, np.float32))[2:4] for _ in range(ONE_HOLD_EPISODE_STEPS)]
    assert ends == [(False, False)] * (ONE_HOLD_EPISODE_STEPS - 1) + [(False, True)]
    one = gymnasium.make("fbl_drake/ArmHand-v1", episode_steps=1).unwrapped
    one.reset(seed=2)
    assert one.step(np.zeros(7, np.float32))[3] is True
    with pytest.raises(ConfigError, match="episode_steps must be an integer >= 1, got 0"):
        gymnasium.make("fbl_drake/Arm-v1", episode_steps=0)
    with pytest.raises(gymnasium.error.DeprecatedEnv, match="Arm-v1"):
        gymnasium.make("fbl_drake/Arm-v0")
