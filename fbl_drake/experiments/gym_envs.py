"""The entry point of the Gymnasium ids (:mod:`fbl_drake.envs.registration`): a family's
learning problem from its experiment config, as a :class:`LinearizationEnv`."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from fbl_drake import checks
from fbl_drake.envs.linearization_env import LinearizationEnv
from fbl_drake.experiments.config import load_config
from fbl_drake.experiments.train_job import build_problem


def make_env(
    system: str,
    config: str | Path | None = None,
    overrides: Sequence[str] = (),
    **env_options: Any,
) -> LinearizationEnv:
    """The Gymnasium environment of ``system``: its default experiment, then the YAML file
    ``config``, then ``KEY=VALUE`` ``overrides`` (as ``python -m fbl_drake train`` reads
    them; the system is always ``system``), with ``env_options`` passed to
    :class:`LinearizationEnv` (``action``, ``action_scale``, ``state_bound``,
    ``episode_steps``).

    ``gymnasium.make("fbl_drake/Arm-v1", overrides=["dt=0.02"], action="input")``
    calls it with the id's system.

    Raises:
        ConfigError: for an invalid config or override (the message names it).
    """
    if isinstance(overrides, str):
        raise checks.ConfigError(
            f"overrides must be a list of KEY=VALUE strings, got {overrides!r}"
        )
    settings = load_config(config, [*overrides, f"system={system}"])
    return LinearizationEnv(build_problem(settings), **env_options)
