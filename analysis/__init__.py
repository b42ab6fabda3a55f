"""Analysis tools: persistency of excitation and the convexity of the learning problem."""

from fbl_drake.analysis.persistency_of_excitation import (
    ExcitationReport,
    design_gram,
    excitation_of_batch,
    excitation_of_distribution,
    excitation_report,
)

__all__ = [
    "ExcitationReport",
    "design_gram",
    "excitation_of_batch",
    "excitation_of_distribution",
    "excitation_report",
]
