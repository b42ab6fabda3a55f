"""The one interface every plant family offers: true plant and nominal model from parameters."""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydrake.multibody.plant import MultibodyPlant


@dataclass(frozen=True)
class StateBox:
    """An axis-aligned box of states, sampled uniformly: the distribution X of the paper.

    Args:
        low: lower corner, one entry per state.
        high: upper corner, one entry per state (``high >= low``).
    """

    low: tuple[float, ...]
    high: tuple[float, ...]

    def __post_init__(self) -> None:
        low, high = np.asarray(self.low, float), np.asarray(self.high, float)
        if low.shape != high.shape or low.ndim != 1:
            raise ValueError(f"StateBox low {self.low} and high {self.high} must be equal-length")
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(high >= low)):
            raise ValueError(
                f"StateBox needs finite low <= high, got low={self.low} high={self.high}"
            )

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """Draw ``n`` states, shape (n, num_states)."""
        low, high = np.asarray(self.low), np.asarray(self.high)
        return rng.uniform(low, high, size=(n, low.size))


class PlantFactory(abc.ABC):
    """Makes the true plant and nominal models of one plant family from parameters.

    Subclasses fix the structure (state, output, vector relative degree) and build a system
    from a parameter dataclass, so true plant and nominal model come from the same code.
    """

    #: Short name used by the CLI and in run folders.
    name: str
    #: Vector relative degree (gamma_1, ..., gamma_q) of the output.
    relative_degree: tuple[int, ...]
    #: Indices of states that are angles (they enter learned bases as sin/cos).
    angle_indices: tuple[int, ...] = ()

    @abc.abstractmethod
    def true_params(self) -> Any:
        """The parameters of the plant that is actually simulated."""

    @abc.abstractmethod
    def nominal_params(self, scale: float) -> Any:
        """The rough model: the true parameters scaled by ``scale``."""

    @abc.abstractmethod
    def make_plant(self, params: Any) -> MultibodyPlant:
        """A finalized continuous-time plant built from ``params``."""

    @abc.abstractmethod
    def default_state_box(self) -> StateBox:
        """The default distribution X of initial states."""

    @property
    def num_outputs(self) -> int:
        return len(self.relative_degree)

    @property
    def num_states(self) -> int:
        return len(self.default_state_box().low)

    @abc.abstractmethod
    def xi_selector(self) -> np.ndarray:
        """Matrix S with xi = S x: the outputs and their derivatives below gamma, stacked per
        output (y_1, y_1', ..., y_q, ...), for plants where xi is linear in the state."""
