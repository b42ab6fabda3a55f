"""Corrections linear in theta: beta_theta = Theta_b phi(z(x)), alpha_theta = sum theta_k phi_k."""

from __future__ import annotations

import numpy as np
import torch

from fbl_drake.bases.angle_features import AngleFeatures
from fbl_drake.bases.basis import Basis
from fbl_drake.bases.parameterization import Parameterization


class LinearCorrection(Parameterization):
    """Delta u_i = psi(x, v) . theta_i with psi = (phi, phi v_1, ..., phi v_q).

    Every entry of beta_theta and of alpha_theta is its own combination of the K basis
    functions, so theta has m K (1 + q) entries, stored output by output (input by input
    of Delta u).

    Args:
        features: the feature map z(x).
        basis: K functions of z.
        num_inputs: m, the number of inputs (entries of Delta u).
        num_outputs: q, the number of virtual inputs v (default: m).
    """

    is_linear = True

    def __init__(
        self,
        features: AngleFeatures,
        basis: Basis,
        num_inputs: int,
        num_outputs: int | None = None,
    ):
        if basis.num_features != features.num_features:
            raise ValueError(
                f"basis takes {basis.num_features} features but the feature map gives {features.num_features}"
            )
        num_outputs = self.checked_num_outputs(num_inputs, num_outputs)
        self.features = features
        self.basis = basis
        self.num_states = features.num_states
        self.num_inputs = int(num_inputs)
        self.num_outputs = int(num_outputs)
        self.num_design = basis.num_functions * (1 + self.num_outputs)
        self.num_parameters = self.num_inputs * self.num_design

    def initial_parameters(self) -> np.ndarray:
        return np.zeros(self.num_parameters)

    def design(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """psi(x, v) of shape (..., K (1 + q)), shared by all outputs."""
        x, v = np.asarray(x, float), np.asarray(v, float)
        if v.shape[-1] != self.num_outputs:
            raise ValueError(
                f"v must have {self.num_outputs} entries (q, the virtual inputs), got shape "
                f"{v.shape}"
            )
        phi = self.basis(self.features(x))
        blocks = [phi] + [phi * v[..., j : j + 1] for j in range(self.num_outputs)]
        return np.concatenate(blocks, axis=-1)

    def correction(self, theta: np.ndarray, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        x, v = np.asarray(x, float), np.asarray(v, float)
        m, q = self.num_inputs, self.num_outputs
        if x.ndim == 1 and v.shape == (q,):  # one control step: the fast path
            # Theta_i psi = (1, v) . (the (1 + q) blocks of theta_i times phi): one
            # (m (1 + q), K) product with phi, without forming psi's K (1 + q) entries.
            phi = self.basis(self.features(x))
            blocks = np.reshape(theta, (m * (1 + q), self.basis.num_functions)) @ phi
            return blocks.reshape(m, 1 + q) @ np.concatenate(([1.0], v))
        weights = np.reshape(theta, (m, self.num_design))
        return self.design(x, v) @ weights.T

    def correction_torch(
        self, theta: torch.Tensor, x: torch.Tensor, v: torch.Tensor
    ) -> torch.Tensor:
        psi = torch.as_tensor(
            self.design(x.detach().numpy(), v.detach().numpy()), dtype=theta.dtype
        )
        return psi @ theta.reshape(self.num_inputs, self.num_design).T
