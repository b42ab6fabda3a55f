"""Gymnasium ids: ``gymnasium.make("fbl_drake/DoublePendulum-v0")`` after ``import
fbl_drake.envs``, one id per plant family, each with its spec (the ``gym`` extra)."""

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium", reason="the gym extra is not installed")

import fbl_drake.envs  # noqa: E402
from fbl_drake.envs import LinearizationEnv, env_id, register_envs  # noqa: E402
from fbl_drake.experiments.config import SYSTEMS, load_config  # noqa: E402
from fbl_drake.experiments.train_job import build_problem  # noqa: E402


def test_every_family_has_one_registered_id_with_its_spec():
    ids = {system: env_id(system) for system in SYSTEMS}
    assert ids["double-pendulum"] == "fbl_drake/DoublePendulum-v0"
    assert set(fbl_drake.envs.ENV_IDS) == set(ids.values())
    for system, name in ids.items():
        spec = gymnasium.spec(name)
        assert spec.namespace == "fbl_drake" and spec.version == 0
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
