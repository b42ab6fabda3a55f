"""The internal states of an underactuated plant during tracking: their range, their stop.

The linearizing law controls xi alone; the states xi leaves free (the zero dynamics,
``PlantFactory.internal_states``) go where the plant takes them. A tracking run reports
their range, and stops, with a :class:`InternalStateStop` naming the state, its value, the
bound and the time, as soon as one leaves its bound (docs/underactuated.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fbl_drake.plants.plant_factory import PlantFactory


@dataclass(frozen=True)
class InternalStateStop:
    """Why a tracking run stopped: an internal state left its bound.

    Attributes:
        name: the state's name (``pole_q``).
        index: its index in the plant state.
        value: its value when the run stopped.
        low, high: its bound.
        time: the simulated time of the stop (s).
    """

    name: str
    index: int
    value: float
    low: float
    high: float
    time: float

    def message(self) -> str:
        """One line: which state, its value, the bound, the time."""
        return (
            f"internal state {self.name} = {self.value:.4g} left its bound "
            f"[{self.low:.4g}, {self.high:.4g}] at t = {self.time:.4g} s"
        )

    def to_dict(self) -> dict[str, float | int | str]:
        """The stop as JSON-ready values, its message included."""
        return {
            "name": self.name,
            "index": self.index,
            "value": self.value,
            "low": self.low,
            "high": self.high,
            "time": self.time,
            "message": self.message(),
        }


@dataclass(frozen=True)
class InternalStates:
    """The internal states a tracking run reports and keeps within bounds.

    Attributes:
        indices: their indices in the plant state.
        names: one name per index.
        bounds: one (low, high) per index (None: reported, never stopped).
    """

    indices: tuple[int, ...]
    names: tuple[str, ...]
    bounds: tuple[tuple[float, float], ...] | None = None

    def __post_init__(self) -> None:
        if len(self.names) != len(self.indices):
            raise ValueError(f"internal states {self.indices} need one name each, got {self.names}")
        if self.bounds is None:
            return
        if len(self.bounds) != len(self.indices):
            raise ValueError(
                f"internal states {self.indices} need one (low, high) bound each, got {self.bounds}"
            )
        for name, (low, high) in zip(self.names, self.bounds, strict=True):
            if math.isnan(low) or math.isnan(high) or not low < high:
                raise ValueError(
                    f"internal state {name}'s bound must be (low, high) with low < high, got "
                    f"({low}, {high})"
                )

    @classmethod
    def of(cls, factory: PlantFactory) -> InternalStates | None:
        """``factory``'s internal states, named by its ``state_names()`` (else ``x[i]``),
        with its ``internal_bounds``; None for a family without internal states."""
        indices = tuple(int(i) for i in factory.internal_states)
        if not indices:
            return None
        names = factory.state_names()
        labels = tuple(names[i] if names else f"x[{i}]" for i in indices)
        bounds = factory.internal_bounds
        if bounds is not None:
            bounds = tuple((float(low), float(high)) for low, high in bounds)
        return cls(indices, labels, bounds)

    def check_size(self, num_states: int) -> None:
        """Raise ValueError if an index is not a state of a plant with ``num_states``."""
        bad = [i for i in self.indices if not 0 <= i < num_states]
        if bad:
            raise ValueError(
                f"internal state indices {bad} are not states of a plant with {num_states}"
            )

    def violation(self, x: np.ndarray, time: float) -> InternalStateStop | None:
        """The first internal state of ``x`` outside its bound at ``time`` (None: all
        inside, or no bounds)."""
        if self.bounds is None:
            return None
        for index, name, (low, high) in zip(self.indices, self.names, self.bounds, strict=True):
            value = float(x[index])
            if not low <= value <= high:  # a NaN is outside too
                return InternalStateStop(name, index, value, low, high, float(time))
        return None

    def ranges(
        self, x: np.ndarray, stop: InternalStateStop | None = None
    ) -> dict[str, tuple[float, float]]:
        """Each internal state's (min, max) over the samples ``x`` (N, n) and, for a run
        that stopped, the value at the stop (nan for a run without samples)."""
        ranges = {}
        for index, name in zip(self.indices, self.names, strict=True):
            values = list(np.asarray(x, float)[:, index]) if len(x) else []
            if stop is not None and stop.index == index:
                values.append(stop.value)
            ranges[name] = (float(min(values)), float(max(values))) if values else (math.nan,) * 2
        return ranges
