"""Gymnasium ids of the plant families: ``gymnasium.make("fbl_drake/DoublePendulum-v0")``.

The ids are registered when :mod:`fbl_drake.envs` is imported. Each names a family of
``fbl_drake.experiments.systems.SYSTEMS``; its entry point,
:func:`fbl_drake.experiments.gym_envs.make_env`, builds the family's learning problem from
its default experiment (plus a config file and overrides, if given) and wraps it in a
:class:`~fbl_drake.envs.LinearizationEnv`. Gymnasium resolves an entry point only when an
environment is made, so registering costs nothing and this layer imports nothing above it.
"""

from __future__ import annotations

import gymnasium

from fbl_drake import checks

#: The Gymnasium namespace of every id.
NAMESPACE = "fbl_drake"
#: Version of an id (bumped when an episode's meaning changes) unless VERSIONS says otherwise.
VERSION = 0
#: Versions of the ids whose episodes changed: the arm's families, v1, episodes of several
#: holds (v0: of their training rollouts' one hold).
VERSIONS = {"arm": 1, "arm-hand": 1}
#: Where Gymnasium finds the environments (resolved at ``gymnasium.make``).
ENTRY_POINT = "fbl_drake.experiments.gym_envs:make_env"
#: Each plant family (a key of ``systems.SYSTEMS``) and the name of its id.
FAMILIES = {
    "double-pendulum": "DoublePendulum",
    "quadrotor": "Quadrotor",
    "arm": "Arm",
    "cart-pole": "CartPole",
    "acrobot": "Acrobot",
    "arm-hand": "ArmHand",
}


def env_id(system: str) -> str:
    """The Gymnasium id of a plant family, e.g. ``fbl_drake/DoublePendulum-v0``.

    Raises:
        ConfigError: for a family that has no id.
    """
    if system not in FAMILIES:
        raise checks.ConfigError(
            f"no Gymnasium id for system {system!r}; families: {sorted(FAMILIES)}"
        )
    return f"{NAMESPACE}/{FAMILIES[system]}-v{VERSIONS.get(system, VERSION)}"


def register_envs() -> tuple[str, ...]:
    """Register one id per family (again-safe: ids already registered are kept); returns
    the ids."""
    ids = []
    for system in FAMILIES:
        name = env_id(system)
        if name not in gymnasium.registry:
            gymnasium.register(name, entry_point=ENTRY_POINT, kwargs={"system": system})
        ids.append(name)
    return tuple(ids)
