"""Reference chains, relative degree and exact discretisation."""

from fbl_drake.linearization.reference_chains import (
    BrunovskyMatrices,
    CheckRelativeDegree,
    DiscretizeExactly,
    ReferenceModel,
)

__all__ = ["BrunovskyMatrices", "CheckRelativeDegree", "DiscretizeExactly", "ReferenceModel"]
