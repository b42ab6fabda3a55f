"""How well the (x, v) a run has learned from excite its basis, kept as the run goes."""

from fbl_drake.analysis.running_gram import RunningGram
from fbl_drake.analysis.visited_transitions import VisitedTransitions
from fbl_drake.bases.linear_correction import LinearCorrection
from fbl_drake.learning.rollout_batch import RolloutBatch


class VisitedCoverage:
    """The Gram matrix G = sum psi psi^T of every valid transition a run has learned from
    (a :class:`RunningGram`), and its figures after each epoch: ``visited_rank``,
    ``visited_rank_deficit`` (the basis size minus the rank), ``visited_lambda_min`` (on
    G's numerical range) and ``visited_condition`` (on the range).

    Args:
        parameterization: the run's correction (linear in theta).
        visited: what a resumed run had visited (its ``visited.npz``: every transition up
            to 100,000, a systematic sample beyond), or None.
    """

    def __init__(self, parameterization: LinearCorrection, visited: VisitedTransitions | None):
        self.gram = RunningGram(parameterization)
        if visited is not None and len(visited):
            self.gram.add(visited.x, visited.v)

    def add(self, batch: RolloutBatch) -> dict[str, float]:
        """Add an epoch's valid transitions; the figures after them."""
        transitions = batch.transitions()
        if len(transitions["x"]):
            self.gram.add(transitions["x"], transitions["v"])
        if self.gram.num_samples == 0:
            return {}
        report = self.gram.report()
        return {
            "visited_rank": report.rank,
            "visited_rank_deficit": report.dimension - report.rank,
            "visited_lambda_min": report.min_range_eigenvalue,
            "visited_condition": report.range_condition_number,
        }
