"""Build a learned correction's parameterization from its settings."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np

from fbl_drake import checks
from fbl_drake.bases.angle_features import AngleFeatures
from fbl_drake.bases.basis_config import BASES, BasisConfig, MlpConfig, RbfConfig
from fbl_drake.bases.gaussian_rbf_basis import GaussianRbfBasis
from fbl_drake.bases.linear_correction import LinearCorrection
from fbl_drake.bases.mlp_correction import MlpCorrection
from fbl_drake.bases.parameterization import Parameterization
from fbl_drake.bases.polynomial_basis import PolynomialBasis

BASIS_KINDS = tuple(BASES)


def basis_settings(basis: BasisConfig | str, **settings: Any) -> BasisConfig:
    """``basis`` as a settings object: a kind's name (``"rbf"``) gives that kind's defaults
    (:mod:`fbl_drake.bases.basis_config`), and ``settings`` replace some of them.

    Raises:
        ConfigError: for an unknown kind, a setting the kind does not have, or a bad value.
    """
    if isinstance(basis, str):
        if basis not in BASES:
            raise checks.ConfigError(f"unknown basis {basis!r}; expected one of {BASIS_KINDS}")
        basis = BASES[basis]()
    names = {f.name for f in dataclasses.fields(basis)}
    unknown = sorted(set(settings) - names)
    if unknown:
        raise checks.ConfigError(
            f"the {basis.kind} basis has no setting {', '.join(unknown)}; its settings: "
            f"{', '.join(sorted(names))}"
        )
    basis = dataclasses.replace(basis, **settings)
    basis.validate()
    return basis


def make_parameterization(
    basis: BasisConfig | str,
    state_samples: np.ndarray,
    angle_indices: Sequence[int],
    num_inputs: int,
    rng: np.random.Generator,
    feature_indices: Sequence[int] | None = None,
    input_scale: Sequence[float] | None = None,
    num_outputs: int | None = None,
    **settings: Any,
) -> Parameterization:
    """A correction on standardised (sin q, cos q, other states) features.

    Args:
        basis: its settings (:class:`~fbl_drake.bases.basis_config.PolynomialConfig`,
            ``RbfConfig``: both linear in theta; ``MlpConfig``: a tanh network), or a
            kind's name, ``"polynomial"``, ``"rbf"`` or ``"mlp"``, for that kind's defaults.
        state_samples: (N, n) samples of X, used to standardise features and place centres.
        angle_indices: which states are angles.
        num_inputs: m, the plant's inputs (entries of Delta u).
        rng: the generator that places RBF centres or draws the MLP's initial weights.
        feature_indices: the states that enter the features (default: all).
        input_scale: ``mlp`` only: the network's outputs are in these units per input
            (see :class:`MlpCorrection`); linear bases need none (least squares is
            invariant to it).
        num_outputs: q, the virtual inputs (entries of v; default: m).
        **settings: settings of the kind that replace those of ``basis`` (``degree=3``).

    Raises:
        ConfigError: for an unknown kind, a setting the kind lacks, or a bad value.
    """
    basis = basis_settings(basis, **settings)
    state_samples = np.asarray(state_samples, float)
    features = AngleFeatures(state_samples.shape[1], angle_indices, state_samples, feature_indices)
    if isinstance(basis, MlpConfig):
        return MlpCorrection(
            features,
            num_inputs,
            basis.hidden_sizes,
            rng,
            input_scale=input_scale,
            structure=basis.mlp_structure,
            num_outputs=num_outputs,
        )
    if isinstance(basis, RbfConfig):
        functions = GaussianRbfBasis.from_samples(
            features(state_samples), basis.num_functions, basis.width_scale, rng
        )
    else:
        caps = [basis.degree] * features.num_features
        k = len(features.angle_indices)  # the features are (sin q, cos q, other states)
        if basis.cos_degree is not None:
            caps[k : 2 * k] = [min(basis.degree, basis.cos_degree)] * k
        functions = PolynomialBasis(features.num_features, basis.degree, caps)
    return LinearCorrection(features, functions, num_inputs, num_outputs)
