"""A robot's own motion whose joint rates spread over X's rate range: each joint bounces
through X's box at rates drawn uniformly, switching at random times."""

from __future__ import annotations

import numpy as np

from fbl_drake import checks
from fbl_drake.linearization.reference_chains import ReferenceModel
from fbl_drake.robot.exploratory_motion import ExploratoryMotion


class BouncingMotion(ExploratoryMotion):
    """Rates, not targets: each output's desired rate w_j is drawn uniformly in
    ``[-0.9 rate_limit, 0.9 rate_limit]`` and held for a time drawn uniformly in
    ``[target_period / 4, target_period]``; the desired rate ramps to it at ``acceleration``, and turns
    toward the box's inside when the output's stopping point (at that acceleration) would
    leave the box. The desired outputs integrate the rates, so they cover the box (X's
    output range shrunk by ``inset``) while the rates spread over X's rate range: the
    minimum-jerk segments of :class:`ExploratoryMotion` spend most of their time near
    rest (measured on the stand-in: joint rates with a standard deviation of 0.01-0.19
    rad/s, against 0.29 for X's uniform +-0.5).

    The virtual input is :class:`ExploratoryMotion`'s: v = y_d'' - K (xi - xi_d) minus the
    integral action; :meth:`recentre` turns every output toward the box's centre.

    Args:
        reference, y_low, y_high, rate_limit, rng: as :class:`ExploratoryMotion`'s.
        acceleration: the ramp between rates (rad/s^2, > 0).
        **options: :class:`ExploratoryMotion`'s ``target_period`` (here the longest hold
            of a drawn rate, s), ``gain``, ``inset`` and ``integral``.
    """

    def __init__(
        self,
        reference: ReferenceModel,
        y_low: np.ndarray,
        y_high: np.ndarray,
        rate_limit: float,
        rng: np.random.Generator,
        acceleration: float = 2.0,
        **options: float,
    ):
        super().__init__(reference, y_low, y_high, rate_limit, rng, **options)
        self._top = 0.9 * checks.positive("rate_limit", rate_limit)
        self._acceleration = checks.positive("acceleration", acceleration, "rad/s^2")
        self._state: dict[str, np.ndarray] | None = None
        self._time = 0.0

    def restart(self) -> None:
        super().restart()
        self._state = None

    def recentre(self, t: float, y: np.ndarray) -> None:
        """Go from ``y`` toward the box's centre: the desired outputs start where the
        outputs are, every rate turned inward for a full period (unless already on the
        way: restarting at every step outside X would move y_d with y, and the feedback
        would vanish)."""
        y = np.asarray(y, float)
        state = self._start(t, y) if self._state is None else self._state
        toward = np.sign(self.centre - y)
        if np.all(toward * state["target"] > 0) and np.all(t < state["next"]):
            return
        state["y"] = y.copy()
        state["target"] = toward * self._top
        state["next"] = np.full(len(toward), t + self._period)

    def _start(self, t: float, y: np.ndarray) -> dict[str, np.ndarray]:
        n = len(self._low)
        self._state = {
            "y": np.clip(np.asarray(y, float), self._low, self._high),
            "rate": np.zeros(n),
            "target": self._rng.uniform(-self._top, self._top, n),
            "next": t + self._rng.uniform(0.25 * self._period, self._period, n),
        }
        self._time = t
        return self._state

    def desired(self, t: float, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        step = t - self._time
        if self._state is None or not 0.0 <= step <= 1.0:  # first call, or a clock jump
            self._start(t, y)
            step = 0.0
        state, a = self._state, self._acceleration
        due = t >= state["next"]
        if due.any():
            count = int(due.sum())
            state["target"][due] = self._rng.uniform(-self._top, self._top, count)
            state["next"][due] = t + self._rng.uniform(0.25 * self._period, self._period, count)
        rate = state["rate"]
        # The stopping point one step on (the ramp begins at the next call).
        stop = state["y"] + rate * max(step, self._dt) + rate * np.abs(rate) / (2 * a)
        state["target"] = np.where(stop > self._high, -np.abs(state["target"]), state["target"])
        state["target"] = np.where(stop < self._low, np.abs(state["target"]), state["target"])
        if step > 0:
            accel = np.clip((state["target"] - rate) / step, -a, a)
            new_rate = rate + accel * step
            state["y"] = state["y"] + 0.5 * (rate + new_rate) * step
            state["rate"] = new_rate
        else:
            accel = np.clip(state["target"] - rate, -a, a)
        self._time = t
        return state["y"].copy(), state["rate"].copy(), accel
