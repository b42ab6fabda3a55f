"""A source that plays back a table of per-sample values, held for one sample period each."""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from fbl_drake import checks


class SampleSequenceSource(LeafSystem):
    """Output y(t) = table[k] for t in [k dt, (k+1) dt), the last row held afterwards.

    The table is a numeric parameter of the Context, so each rollout draws its virtual
    inputs v_k or exploration noise w_k from a seeded generator outside the diagram and
    writes them in; no random numbers are drawn inside a Calc.

    Ports:
        y (output): size ``size``.

    Args:
        size: entries per sample.
        num_samples: rows of the table (>= 1).
        period: the sample period dt (> 0).
    """

    def __init__(self, size: int, num_samples: int, period: float):
        super().__init__()
        period = checks.positive("sample period", period)
        if size < 1 or num_samples < 1:
            raise ValueError(f"size and num_samples must be >= 1, got {size}, {num_samples}")
        self._size, self._num_samples, self._period = int(size), int(num_samples), float(period)
        self._table_index = self.DeclareNumericParameter(BasicVector(np.zeros(size * num_samples)))
        self.DeclareVectorOutputPort("y", size, self._calc_y)

    @property
    def num_samples(self) -> int:
        return self._num_samples

    def SetTable(self, context: Context, table: np.ndarray) -> None:
        """Write a (num_samples, size) table into this system's context."""
        table = np.asarray(table, float)
        if table.shape != (self._num_samples, self._size):
            raise ValueError(
                f"table must have shape ({self._num_samples}, {self._size}), got {table.shape}"
            )
        if not np.all(np.isfinite(table)):
            raise ValueError(f"table of {self.get_name()!r} holds non-finite values")
        context.get_mutable_numeric_parameter(self._table_index).SetFromVector(table.ravel())

    def _calc_y(self, context: Context, output: BasicVector) -> None:
        k = min(int(math.floor(context.get_time() / self._period + 1e-9)), self._num_samples - 1)
        table = context.get_numeric_parameter(self._table_index).value()
        output.SetFromVector(table[k * self._size : (k + 1) * self._size])
