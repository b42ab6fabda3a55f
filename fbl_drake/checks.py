"""The library's value checks, in one place.

Each function checks one value where it enters the library (a config setting, a public
constructor's argument) and returns it, converted, or raises :class:`ConfigError` (a
``ValueError``) with a message that names the setting, what is expected and the value
given: ``nominal_scale must be a finite number > 0, got -1``. Code behind those boundaries
trusts its inputs and does not check again.

:class:`ConfigError` is the error of a user's input (a setting, a config file, an
argument): the command line prints it as one line and exits 2. Any other exception is a
bug of the library, and keeps its traceback.
"""

import math
from collections.abc import Collection
from dataclasses import fields
from numbers import Integral, Real

__all__ = [
    "ConfigError",
    "at_least",
    "boolean",
    "finite",
    "finite_number",
    "greater_than",
    "integer",
    "key",
    "non_negative",
    "one_of",
    "parameter_fields",
    "positive",
]


class ConfigError(ValueError):
    """A bad setting, config file or argument: the message names it, what is expected and
    the value given (``learner.epochs must be an integer >= 1, got 0``)."""


def key(prefix: str, name: str) -> str:
    """The full key of setting ``name`` of the settings at ``prefix``: ``learner.rounds``
    (the experiment's own settings have the empty prefix: ``seed``).

    Every settings dataclass names its settings so, in ``validate(prefix)``, whose default
    ``prefix`` is its own key in the experiment config (``learner``, ``tracking``).
    """
    return f"{prefix}.{name}" if prefix else name


def _is_number(value: object) -> bool:
    return isinstance(value, Real) and not isinstance(value, bool)


def _fail(name: str, expected: str, value: object, unit: str) -> ConfigError:
    unit = f" ({unit})" if unit else ""
    return ConfigError(f"{name} must be {expected}{unit}, got {value!r}")


def finite(name: str, value: object, unit: str = "") -> float:
    """``value`` as a float; it must be a finite number."""
    if not (_is_number(value) and math.isfinite(value)):
        raise _fail(name, "finite", value, unit)
    return float(value)


def finite_number(name: str, value: object, unit: str = "") -> float:
    """``value`` as a float; it must be a finite number (the wording of settings that
    could be mistaken for a string or a bool: ``level must be a finite number``)."""
    if not (_is_number(value) and math.isfinite(value)):
        raise _fail(name, "a finite number", value, unit)
    return float(value)


def positive(name: str, value: object, unit: str = "") -> float:
    """``value`` as a float; it must be a finite number > 0."""
    if not (_is_number(value) and math.isfinite(value) and value > 0):
        raise _fail(name, "a finite number > 0", value, unit)
    return float(value)


def non_negative(name: str, value: object, unit: str = "") -> float:
    """``value`` as a float; it must be a finite number >= 0."""
    if not (_is_number(value) and math.isfinite(value) and value >= 0):
        raise _fail(name, "finite and >= 0", value, unit)
    return float(value)


def greater_than(name: str, value: float, bound: float, unit: str = "") -> float:
    """``value``, which must be > ``bound`` (infinite values allowed: check :func:`finite`
    first where they are not)."""
    if not (_is_number(value) and value > bound):
        raise _fail(name, f"> {bound:g}", value, unit)
    return value


def at_least(name: str, value: float, minimum: float, unit: str = "") -> float:
    """``value``, which must be >= ``minimum`` (a number; integers keep their type)."""
    if not (_is_number(value) and value >= minimum):
        raise _fail(name, f">= {minimum:g}", value, unit)
    return value


def integer(name: str, value: object, minimum: int = 1) -> int:
    """``value`` as an int; it must be a whole number (not a bool) >= ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, Integral) or value < minimum:
        raise _fail(name, f"an integer >= {minimum}", value, "")
    return int(value)


def boolean(name: str, value: object) -> bool:
    """``value``, which must be true or false (not a number)."""
    if not isinstance(value, bool):
        raise ConfigError(f"{name} must be true or false, got {value!r}")
    return value


def one_of(name: str, value: object, choices: Collection) -> object:
    """``value``, which must be one of ``choices``."""
    if value not in choices:
        raise ConfigError(f"{name} {value!r} unknown; expected one of {tuple(choices)}")
    return value


def parameter_fields(params: object, positive: Collection[str]) -> None:
    """Check every field of the dataclass ``params`` (physical parameters): all finite,
    then > 0 those named in ``positive`` (masses, lengths), then >= 0 the others
    (friction, gravity); the messages name ``ClassName.field``."""
    named = [
        (f"{type(params).__name__}.{f.name}", getattr(params, f.name), f.name in positive)
        for f in fields(params)
    ]
    for name, value, _ in named:
        finite(name, value)
    for name, value, must_be_positive in named:
        if must_be_positive:
            greater_than(name, value, 0)
    for name, value, must_be_positive in named:
        if not must_be_positive:
            at_least(name, value, 0)
