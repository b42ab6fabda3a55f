"""Gymnasium environments over fbl-drake's diagrams (the ``gym`` extra:
``pip install 'fbl-drake[gym]'``).

Importing this package registers one Gymnasium id per plant family
(``gymnasium.make("fbl_drake/DoublePendulum-v0")``; :data:`ENV_IDS`)."""

try:
    import gymnasium  # noqa: F401
except ImportError as error:  # pragma: no cover - depends on the installed extras
    raise ImportError("fbl_drake.envs needs Gymnasium: pip install 'fbl-drake[gym]'") from error

from fbl_drake.envs.linearization_env import ACTIONS, LinearizationEnv
from fbl_drake.envs.registration import env_id, register_envs

#: The registered ids, one per plant family.
ENV_IDS = register_envs()

__all__ = ["ACTIONS", "ENV_IDS", "LinearizationEnv", "env_id", "register_envs"]
