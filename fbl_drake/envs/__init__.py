"""Gymnasium environments over fbl-drake's diagrams (the ``gym`` extra:
``pip install 'fbl-drake[gym]'``)."""

try:
    import gymnasium  # noqa: F401
except ImportError as error:  # pragma: no cover - depends on the installed extras
    raise ImportError("fbl_drake.envs needs Gymnasium: pip install 'fbl-drake[gym]'") from error

from fbl_drake.envs.linearization_env import ACTIONS, LinearizationEnv

__all__ = ["ACTIONS", "LinearizationEnv"]
