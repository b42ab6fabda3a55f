"""The C++ form of a per-rollout table source: Drake's TrajectorySource of a held table."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import Context
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from fbl_drake import checks

#: A sample time within this fraction of dt below t_k reads row k, as in
#: :class:`~fbl_drake.systems.sample_sequence_source.SampleSequenceSource`.
TIME_SLACK = 1e-9


class HeldTableSource(TrajectorySource):
    """Output y(t) = table[k] for t in [k dt, (k+1) dt), the last row held afterwards:
    Drake's C++ ``TrajectorySource`` of a zero-order-hold ``PiecewisePolynomial``.

    The same outputs as :class:`~fbl_drake.systems.sample_sequence_source.SampleSequenceSource`
    (a test checks every row at and between the sample times), without a Python call when
    it is evaluated. Unlike that block, the table lives in the System, not in a Context:
    :meth:`SetTable` replaces the trajectory, so every context of this System sees the
    last table written (a rollout worker owns its diagram and its one context).

    Ports:
        y (output): size ``size`` (the source's only output port).

    Args:
        size: entries per sample.
        num_samples: rows of the table (>= 1).
        period: the sample period dt (> 0).
    """

    def __init__(self, size: int, num_samples: int, period: float):
        period = checks.positive("sample period", period)
        if size < 1 or num_samples < 1:
            raise ValueError(f"size and num_samples must be >= 1, got {size}, {num_samples}")
        self._size, self._num_samples = int(size), int(num_samples)
        k = np.arange(1, self._num_samples)
        self._breaks = np.concatenate([[0.0], (k - TIME_SLACK) * period, [num_samples * period]])
        self._samples = np.zeros((self._size, self._num_samples + 1))  # the last row twice
        super().__init__(self._held(self._samples[:, :-1].T))

    @property
    def num_samples(self) -> int:
        return self._num_samples

    def _held(self, table: np.ndarray) -> PiecewisePolynomial:
        self._samples[:, :-1] = table.T
        self._samples[:, -1] = table[-1]
        return PiecewisePolynomial.ZeroOrderHold(self._breaks, self._samples)

    def SetTable(self, context: Context, table: np.ndarray) -> None:
        """Play a (num_samples, size) table from now on (``context`` is not written: the
        table is the System's).

        Raises:
            ValueError: if the table has the wrong shape or non-finite values.
        """
        del context
        table = np.asarray(table, float)
        if table.shape != (self._num_samples, self._size):
            raise ValueError(
                f"table must have shape ({self._num_samples}, {self._size}), got {table.shape}"
            )
        if not np.isfinite(table).all():
            raise ValueError(f"table of {self.get_name()!r} holds non-finite values")
        self.UpdateTrajectory(self._held(table))
