"""The one interface of learned corrections: (theta, x, v) -> beta_theta(x) + alpha_theta(x) v."""

from __future__ import annotations

import abc

import numpy as np
import torch


class Parameterization(abc.ABC):
    """A family of corrections Delta u = beta_theta(x) + alpha_theta(x) v with flat theta.

    Delta u has m entries (``num_inputs``, the plant's inputs), v has q (``num_outputs``,
    the virtual inputs); m = q for a square plant, m > q for a plant with more inputs
    than outputs.
    """

    num_states: int
    num_inputs: int
    num_parameters: int
    #: True when Delta u is linear in theta (the convex case of the paper's Lemma 2).
    is_linear: bool = False

    @property
    def num_outputs(self) -> int:
        """The number of virtual inputs, q (default: ``num_inputs``, as for a square plant)."""
        return self.__dict__.get("_num_outputs", self.num_inputs)

    @num_outputs.setter
    def num_outputs(self, value: int) -> None:
        self.__dict__["_num_outputs"] = int(value)

    @staticmethod
    def checked_num_outputs(num_inputs: int, num_outputs: int | None) -> int:
        """q, ``num_outputs`` (None: m = ``num_inputs``), checked to be in 1..m."""
        num_outputs = num_inputs if num_outputs is None else num_outputs
        if not 1 <= num_outputs <= num_inputs:
            raise ValueError(
                f"a correction needs 1 <= num_outputs (q, virtual inputs) <= num_inputs "
                f"(m, plant inputs), got q = {num_outputs}, m = {num_inputs}"
            )
        return num_outputs

    @abc.abstractmethod
    def initial_parameters(self) -> np.ndarray:
        """The starting theta (zero correction for linear bases)."""

    @abc.abstractmethod
    def correction(self, theta: np.ndarray, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Delta u at states x (..., n) and virtual inputs v (..., q), shape (..., m)."""

    @abc.abstractmethod
    def correction_torch(
        self, theta: torch.Tensor, x: torch.Tensor, v: torch.Tensor
    ) -> torch.Tensor:
        """The same map in torch, differentiable in theta."""

    def check_parameters(self, theta: np.ndarray) -> np.ndarray:
        theta = np.asarray(theta, float)
        if theta.shape != (self.num_parameters,):
            raise ValueError(
                f"{type(self).__name__} expects theta of shape ({self.num_parameters},), got {theta.shape}"
            )
        if not np.all(np.isfinite(theta)):
            raise ValueError("theta holds non-finite values")
        return theta
