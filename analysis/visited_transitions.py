"""The (x, v) a run visited: every training transition, thinned to a fixed budget.

A Gram report of logged data needs the states and virtual inputs the learner actually saw.
Storing every transition of a long run is too much (the quadrotor's PPO budget is millions),
so :class:`VisitedTransitions` keeps a systematic sample: transition i (counted over the
whole run) is kept while i is a multiple of the stride, and the stride doubles whenever the
kept rows would exceed the capacity. The sample stays uniform over the run, in collection
order (consecutive transitions of a rollout stay together for the block bootstrap), and it
is deterministic: a run resumed from a checkpoint no newer than the saved sample (the file
is truncated back to the checkpoint's epoch) ends with the same rows as an uninterrupted
one. The main job saves it every 50 epochs and after the last, so a run interrupted
between saves lacks the transitions of the epochs since the last save.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from fbl_drake import checks
from fbl_drake.learning.rollout_batch import RolloutBatch

DEFAULT_CAPACITY = 100_000


class VisitedTransitions:
    """A systematic sample of the valid (x_k, v_k) of every batch of a run.

    Parameters
    ----------
    capacity : int
        At most this many rows are kept (>= 1).

    Raises
    ------
    ValueError
        If ``capacity`` < 1.

    Examples
    --------
    >>> visited = VisitedTransitions()
    >>> visited.num_seen
    0
    """

    def __init__(self, capacity: int = DEFAULT_CAPACITY):
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self.stride = 1
        self.num_seen = 0
        self._x: np.ndarray | None = None
        self._v: np.ndarray | None = None
        self._index = np.zeros(0, np.int64)  # run-wide transition index of each row
        self._epoch = np.zeros(0, np.int64)  # epoch (1-based) each row was collected in
        self._seen_after: list[int] = []  # num_seen after each epoch

    @property
    def x(self) -> np.ndarray:
        """(T, n) the kept states."""
        return np.zeros((0, 0)) if self._x is None else self._x

    @property
    def v(self) -> np.ndarray:
        """(T, q) the kept virtual inputs."""
        return np.zeros((0, 0)) if self._v is None else self._v

    @property
    def num_epochs(self) -> int:
        return len(self._seen_after)

    def __len__(self) -> int:
        return len(self._index)

    def add(self, batch: RolloutBatch) -> None:
        """Add one epoch's batch (its valid transitions, in rollout order)."""
        t = batch.transitions()
        self.add_rows(t["x"], t["v"])

    def add_rows(self, x: np.ndarray, v: np.ndarray) -> None:
        """Add one epoch's valid transitions (x, v), (T, n) and (T, q), in order."""
        x, v = np.asarray(x, float), np.asarray(v, float)
        index = self.num_seen + np.arange(len(x))
        keep = index % self.stride == 0
        epoch = self.num_epochs + 1
        if self._x is None:
            self._x, self._v = x[keep], v[keep]
        else:
            self._x = np.concatenate([self._x, x[keep]])
            self._v = np.concatenate([self._v, v[keep]])
        self._index = np.concatenate([self._index, index[keep]])
        self._epoch = np.concatenate([self._epoch, np.full(int(keep.sum()), epoch)])
        self.num_seen += len(x)
        self._seen_after.append(self.num_seen)
        while len(self._index) > self.capacity:
            self.stride *= 2
            self._select(self._index % self.stride == 0)

    def truncate(self, num_epochs: int) -> None:
        """Forget the epochs after ``num_epochs`` (a checkpoint older than this file).

        Rows of later epochs are dropped; the stride stays as it is, so the rows kept are
        those an uninterrupted run keeps once it has doubled its stride as often.
        """
        if not 0 <= num_epochs <= self.num_epochs:
            raise ValueError(f"num_epochs must be in [0, {self.num_epochs}], got {num_epochs}")
        self._select(self._epoch <= num_epochs)
        self._seen_after = self._seen_after[:num_epochs]
        self.num_seen = self._seen_after[-1] if self._seen_after else 0

    def save(self, path: str | os.PathLike) -> None:
        """Write the sample to ``path`` (``.npz``), atomically (a temporary file, then a
        rename)."""
        path = Path(path)
        tmp = path.with_name(f".{path.name}.tmp.npz")
        np.savez(
            tmp,
            x=self.x,
            v=self.v,
            index=self._index,
            epoch=self._epoch,
            seen_after=np.asarray(self._seen_after, np.int64),
            stride=self.stride,
            capacity=self.capacity,
        )
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: str | os.PathLike) -> VisitedTransitions:
        """Read a sample written by :meth:`save`.

        Raises
        ------
        FileNotFoundError
            If ``path`` does not exist.
        ConfigError
            If the file is not such a sample.
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no visited transitions at {path}")
        try:
            with np.load(path, allow_pickle=False) as data:
                visited = cls(int(data["capacity"]))
                visited.stride = int(data["stride"])
                visited._x, visited._v = data["x"], data["v"]
                visited._index, visited._epoch = data["index"], data["epoch"]
                visited._seen_after = [int(s) for s in data["seen_after"]]
        except (KeyError, ValueError, OSError) as error:
            raise checks.ConfigError(
                f"{path} is not a file of visited transitions: {error}"
            ) from error
        visited.num_seen = visited._seen_after[-1] if visited._seen_after else 0
        return visited

    def _select(self, mask: np.ndarray) -> None:
        self._index, self._epoch = self._index[mask], self._epoch[mask]
        if self._x is not None:
            self._x, self._v = self._x[mask], self._v[mask]
