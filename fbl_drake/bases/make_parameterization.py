"""Build a learned correction's parameterization from a few named settings."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from fbl_drake.bases.angle_features import AngleFeatures
from fbl_drake.bases.gaussian_rbf_basis import GaussianRbfBasis
from fbl_drake.bases.linear_correction import LinearCorrection
from fbl_drake.bases.mlp_correction import MlpCorrection
from fbl_drake.bases.parameterization import Parameterization
from fbl_drake.bases.polynomial_basis import PolynomialBasis

BASIS_KINDS = ("rbf", "polynomial", "mlp")


def make_parameterization(
    kind: str,
    state_samples: np.ndarray,
    angle_indices: Sequence[int],
    num_inputs: int,
    rng: np.random.Generator,
    num_functions: int = 150,
    width_scale: float = 1.0,
    degree: int = 2,
    feature_indices: Sequence[int] | None = None,
    hidden_sizes: Sequence[int] = (64, 64),
    input_scale: Sequence[float] | None = None,
    mlp_structure: str = "affine",
    cos_degree: int | None = None,
) -> Parameterization:
    """A correction on standardised (sin q, cos q, other states) features.

    Args:
        kind: ``"rbf"`` (Gaussian RBFs with random centres among the samples' features,
            width ``width_scale`` times the median centre distance) or ``"polynomial"``
            (all monomials up to ``degree``), both linear in theta; or ``"mlp"`` (a tanh
            network with ``hidden_sizes``, :class:`MlpCorrection`).
        state_samples: (N, n) samples of X, used to standardise features and place centres.
        angle_indices: which states are angles.
        num_inputs: q.
        rng: the generator that places RBF centres or draws the MLP's initial weights.
        feature_indices: the states that enter the features (default: all).
        input_scale: ``mlp`` only: the network's outputs are in these units per input
            (see :class:`MlpCorrection`); linear bases need none (least squares is
            invariant to it).
        mlp_structure: ``mlp`` only: ``affine`` (beta(x) + alpha(x) v, the paper's) or
            ``joint`` (one network of (x, v)); see :class:`MlpCorrection`.
        cos_degree: ``polynomial`` only (the other kinds ignore it, as they ignore
            ``degree``): the largest power of each cos q feature (None: up to ``degree``).
            1 keeps the span and drops the monomials that sin² + cos² = 1 makes linearly
            dependent (a full-rank Gram matrix); 0 drops cos q altogether (a smaller span).

    Raises:
        ValueError: for an unknown ``kind`` or invalid settings.
    """
    if cos_degree is not None and (
        isinstance(cos_degree, bool)
        or not isinstance(cos_degree, int | np.integer)
        or cos_degree < 0
    ):
        raise ValueError(f"cos_degree must be an integer >= 0 or None, got {cos_degree!r}")
    state_samples = np.asarray(state_samples, float)
    features = AngleFeatures(state_samples.shape[1], angle_indices, state_samples, feature_indices)
    if kind == "rbf":
        basis = GaussianRbfBasis.from_samples(
            features(state_samples), num_functions, width_scale, rng
        )
    elif kind == "polynomial":
        caps = [degree] * features.num_features
        k = len(features.angle_indices)  # the features are (sin q, cos q, other states)
        if cos_degree is not None:
            caps[k : 2 * k] = [min(degree, cos_degree)] * k
        basis = PolynomialBasis(features.num_features, degree, caps)
    elif kind == "mlp":
        return MlpCorrection(
            features,
            num_inputs,
            hidden_sizes,
            rng,
            input_scale=input_scale,
            structure=mlp_structure,
        )
    else:
        raise ValueError(f"unknown basis {kind!r}; expected one of {BASIS_KINDS}")
    return LinearCorrection(features, basis, num_inputs)
