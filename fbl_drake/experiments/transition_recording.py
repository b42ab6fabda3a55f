"""An in-process run's training transitions appended to its run folder (``record_transitions``),
in the transition log a robot run writes, so that ``fbl_drake fit`` refits either."""

from pathlib import Path

import numpy as np

from fbl_drake.learning.rollout_batch import RolloutBatch
from fbl_drake.robot.transition_log import TransitionLog, batch_key

#: The transition log's folder inside a run folder.
TRANSITIONS_DIR = "transitions"


def record_batch(folder: Path, batch: RolloutBatch, theta: np.ndarray | None, meta: dict) -> int:
    """Append the valid transitions of ``batch`` (collected with ``theta``) to the log in
    ``folder``, in the order of :meth:`RolloutBatch.transitions` (rollout by rollout, step
    by step), each with its rollout (``row``), step and time (step x dt).

    A batch is known by :func:`batch_key` of ``theta`` and its x_0 and v: a resumed run
    that collects a batch again (its epoch was logged but not checkpointed) appends only
    the rows the log lacks, so every transition is logged once.

    Returns:
        The records appended.
    """
    n, q, m = batch.x.shape[2], batch.v.shape[2], batch.u.shape[2]
    with TransitionLog(folder, n, m, meta, num_outputs=q) as log:
        number = log.batch_number(batch_key(theta, batch.x[:, 0], batch.v))
        already = len(log.records_of(number)["batch"])
        rows, steps = np.nonzero(batch.valid)  # row-major: the order of transitions()
        for r, k in zip(rows[already:], steps[already:], strict=True):
            log.append(
                number,
                int(r),
                int(k),
                k * float(meta.get("dt", 0.0)),
                True,
                x=batch.x[r, k],
                v=batch.v[r, k],
                u_hat=batch.u_hat[r, k],
                u=batch.u[r, k],
                x_next=batch.x[r, k + 1],
                loss=batch.loss[r, k],
            )
    return max(len(rows) - already, 0)
