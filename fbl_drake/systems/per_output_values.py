"""Per-output settings of reference signals: a scalar for every output or one value each."""

from collections.abc import Sequence

import numpy as np


def PerOutputValues(name: str, value: float | Sequence[float], q: int) -> np.ndarray:
    """A scalar broadcast to q outputs, or a length-q sequence; finite entries only.

    Raises:
        ValueError: naming ``name`` if the value is not numeric, of the wrong length or
            not finite.
    """
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(
            f"{name} must be a number or a sequence of {q} numbers, got {value!r}"
        ) from None
    if array.ndim == 0:
        array = np.full(q, float(array))
    if array.shape != (q,):
        raise ValueError(f"{name} must be a scalar or have length {q}, got {value!r}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return array
