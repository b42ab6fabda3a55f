"""Feature maps and parameterizations of the learned correction."""

from fbl_drake.bases.angle_features import AngleFeatures
from fbl_drake.bases.basis import Basis
from fbl_drake.bases.gaussian_rbf_basis import GaussianRbfBasis
from fbl_drake.bases.linear_correction import LinearCorrection
from fbl_drake.bases.mlp_correction import MLP_STRUCTURES, FlatMlp, MlpCorrection
from fbl_drake.bases.parameterization import Parameterization
from fbl_drake.bases.polynomial_basis import PolynomialBasis

__all__ = [
    "AngleFeatures",
    "Basis",
    "GaussianRbfBasis",
    "FlatMlp",
    "LinearCorrection",
    "MLP_STRUCTURES",
    "MlpCorrection",
    "Parameterization",
    "PolynomialBasis",
]

from fbl_drake.bases.basis_config import (  # noqa: E402
    BASES,
    BasisConfig,
    MlpConfig,
    PolynomialConfig,
    RbfConfig,
)
from fbl_drake.bases.make_parameterization import (  # noqa: E402
    BASIS_KINDS,
    basis_settings,
    make_parameterization,
)

__all__ += [
    "BASES",
    "BASIS_KINDS",
    "BasisConfig",
    "MlpConfig",
    "PolynomialConfig",
    "RbfConfig",
    "basis_settings",
    "make_parameterization",
]
