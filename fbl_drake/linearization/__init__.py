"""Reference chains, relative degree and exact discretisation."""

from fbl_drake.linearization.reference_chains import (
    ReferenceModel,
    brunovsky_matrices,
    check_relative_degree,
    discretize_exactly,
)

__all__ = ["brunovsky_matrices", "check_relative_degree", "discretize_exactly", "ReferenceModel"]
