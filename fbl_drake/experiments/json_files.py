"""Strict JSON for every file the library writes: no ``NaN`` or ``Infinity`` tokens.

Python's ``json`` writes ``NaN``, ``Infinity`` and ``-Infinity`` by default, which is not
JSON: ``jq``, a browser's ``JSON.parse`` and most other readers reject the file. A figure
that is not a finite number (``inf`` for a diverged run, ``nan`` for an undefined ratio)
is written as ``null``; the printed summary keeps ``inf`` and ``nan``.
"""

import json
import math
from typing import Any


def finite_or_none(value: Any) -> Any:
    """``value`` with every non-finite float, nested in dicts, lists and tuples, as None."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {key: finite_or_none(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [finite_or_none(item) for item in value]
    return value


def dumps_strict(value: Any, indent: int | None = None) -> str:
    """JSON text of ``value`` with non-finite floats as ``null`` (always valid JSON)."""
    return json.dumps(finite_or_none(value), indent=indent, allow_nan=False)
