"""The rule that stops a training run which has stopped learning and started diverging.

A policy-gradient run with a step size or an exploration noise that does not suit its
basis does not fail: its loss grows by orders of magnitude and its rollouts diverge, epoch
after epoch, and it spends its whole budget that way (REINFORCE's defaults, tuned on the
paper's RBFs, took the double pendulum's polynomials from 1.8 to 1e6 times the nominal's
loss in three epochs). A run whose rollouts diverge from the first epoch, under the
starting theta, learns nothing either. :class:`DivergenceStop` reads the metrics history
after each epoch and says when to stop; :meth:`Learner.learn
<fbl_drake.learning.learner.Learner.learn>` then writes the checkpoint and raises
:class:`LearningDiverged` with what to change.
"""

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Self

from fbl_drake import checks

__all__ = ["START_ADVICE", "DivergenceStop", "LearningDiverged"]

#: What to change when the rollouts diverge under the starting theta, before any update:
#: the experiment, not the learner's steps.
START_ADVICE = (
    "The rollouts diverged from the first epoch, under the starting correction, so the "
    "experiment rather than the learner's steps is at fault: lower rate_limit (the "
    "initial rates drawn), dt or num_steps (a shorter rollout), or raise nominal_scale "
    "toward 1 (a nominal model closer to the plant)."
)


class LearningDiverged(RuntimeError):
    """A training run stopped by its :class:`DivergenceStop`; the message says why, what
    to change and where the checkpoint is."""


@dataclass
class DivergenceStop:
    """When to stop a run that diverges.

    A run stops after ``patience`` consecutive epochs (after the first) in which either the
    batch loss was at least ``loss_growth`` times the first epoch's (the loss under the
    starting theta, with exploration), or at least ``diverged_share`` of the rollouts
    diverged. When the first epoch has no finite batch loss (every rollout diverged at
    its first step) the share alone decides.

    Attributes:
        enabled: False never stops.
        loss_growth: the factor over the first epoch's batch loss that counts as diverging.
        diverged_share: the share of diverged rollouts in an epoch that counts as diverging.
        patience: consecutive diverging epochs before the run stops.
    """

    enabled: bool = True
    loss_growth: float = 100.0
    diverged_share: float = 0.5
    patience: int = 3

    def validate(self, prefix: str = "divergence_stop") -> Self:
        """Check every setting; raise ConfigError naming the first bad one."""
        checks.boolean(checks.key(prefix, "enabled"), self.enabled)
        checks.greater_than(checks.key(prefix, "loss_growth"), self.loss_growth, 1.0)
        share = checks.positive(checks.key(prefix, "diverged_share"), self.diverged_share)
        if share > 1:
            raise checks.ConfigError(
                f"{checks.key(prefix, 'diverged_share')} must be in (0, 1], got {share!r}"
            )
        checks.integer(checks.key(prefix, "patience"), self.patience)
        return self

    def _diverging(self, row: dict[str, float], first_loss: float | None) -> str | None:
        """Why one epoch counts as diverging (None if it does not; ``first_loss`` None: the
        first epoch had no finite loss to compare with)."""
        loss, rollouts = row["batch_loss"], max(int(row["rollouts"]), 1)
        if first_loss is not None and not (
            math.isfinite(loss) and loss < self.loss_growth * first_loss
        ):
            return f"batch loss {loss / first_loss:.3g} x the first epoch's"
        if self._share_diverged(row):
            return f"{int(row['diverged'])} of {rollouts} rollouts diverged"
        return None

    def _share_diverged(self, row: dict[str, float]) -> bool:
        return int(row["diverged"]) / max(int(row["rollouts"]), 1) >= self.diverged_share

    def diverged_from_start(self, history: Sequence[dict[str, float]]) -> bool:
        """Whether the first epoch of ``history`` already counts as diverging by its share
        of diverged rollouts (the rollouts diverge under the starting theta:
        :data:`START_ADVICE`, not the learner's steps, says what to change)."""
        return bool(history) and self._share_diverged(history[0])

    def reason(self, history: Sequence[dict[str, float]]) -> str | None:
        """Why the run whose metrics are ``history`` should stop now (None: go on).

        Args:
            history: the metrics of every epoch so far (``batch_loss``, ``rollouts``,
                ``diverged``, ``epoch``), oldest first.
        """
        if not self.enabled or len(history) < self.patience + 1:
            return None
        first_loss = history[0]["batch_loss"]
        if not (math.isfinite(first_loss) and first_loss > 0):
            first_loss = None  # no loss to compare with: the share of diverged rollouts alone
        rows = history[-self.patience :]
        recent = [self._diverging(row, first_loss) for row in rows]
        if any(why is None for why in recent):
            return None
        epochs = "; ".join(
            f"epoch {int(row['epoch'])}: {why}" for row, why in zip(rows, recent, strict=True)
        )
        if first_loss is None:  # every epoch so far diverged: say so, epoch 1 apart
            return (
                f"the first epoch had no finite batch loss and the last {self.patience} "
                f"epochs diverged ({epochs})"
            )
        return (
            f"the last {self.patience} epochs diverged (first epoch's batch loss "
            f"{first_loss:.3g}; {epochs})"
        )
