"""Reference chains, relative degree and exact discretisation."""

from fbl_drake.linearization.reference_chains import (
    BrunovskyMatrices,
    DiscretizeExactly,
    ReferenceModel,
)

__all__ = ["BrunovskyMatrices", "DiscretizeExactly", "ReferenceModel"]
