"""Reference chains, relative degree, exact discretisation and the derived linearization."""

from fbl_drake.linearization.derived_linearization import (
    DerivedLinearization,
    derive_linearization,
)
from fbl_drake.linearization.reference_chains import (
    ReferenceModel,
    brunovsky_matrices,
    check_relative_degree,
    discretize_exactly,
)

__all__ = [
    "DerivedLinearization",
    "ReferenceModel",
    "brunovsky_matrices",
    "check_relative_degree",
    "derive_linearization",
    "discretize_exactly",
]
