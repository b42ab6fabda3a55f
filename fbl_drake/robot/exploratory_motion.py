"""The robot's own motion during collection: smooth random targets in X, tracked by LQR on
the reference model."""

from __future__ import annotations

import numpy as np

from fbl_drake import checks
from fbl_drake.linearization.reference_chains import ReferenceModel
from fbl_drake.systems.lqr_tracking_law import LqrTrackingLaw

#: The peak of a minimum-jerk segment's rate, per unit of its travel and duration.
PEAK_RATE = 1.875


def minimum_jerk(tau: float) -> tuple[float, float, float]:
    """s(tau), s'(tau), s''(tau) of the minimum-jerk profile 10 tau^3 - 15 tau^4 + 6 tau^5."""
    tau = min(max(tau, 0.0), 1.0)
    s = tau**3 * (10 - 15 * tau + 6 * tau**2)
    ds = 30 * tau**2 * (1 - tau) ** 2
    dds = 60 * tau * (1 - tau) * (1 - 2 * tau)
    return s, ds, dds


#: The integral action's offset is bounded at this many LQR position gains times the
#: box's range (rad/s^2 per rad): half the box's range times 3 position gains per second.
HOLD_BOUND = 1.5


class ExploratoryMotion:
    """A motion a real arm can follow between transitions: it cannot be reset to x_0 ~ X,
    so collection steers it through X instead.

    The outputs y move from target to target, each target drawn uniformly in the box
    ``[y_low, y_high]`` (X's output range shrunk by ``inset`` at each side), along minimum-
    jerk segments of at least ``target_period`` s (longer when needed to keep the peak rate
    within ``0.8 rate_limit``). The virtual input that follows the motion is
    v = y_d'' - K (xi - xi_d) - k_i int (y - y_d), with K the discrete LQR gain of the
    sampled reference model for weights ``gain`` I : I and the integral term holding the
    targets against the law's own model error; collection adds v_k ~ V to it. :meth:`recentre` sends the
    motion back to the box's centre (a state that left X).

    Relative degree 2 per output (mechanical plants, y = q): xi_d = (y_d, y_d') per output.

    Args:
        reference: the sampled reference model (gives the gain and the xi layout).
        y_low, y_high: the outputs' box in X.
        rate_limit: X's rate range half-width (the motion's peak rate is 0.8 of it).
        rng: the motion's own generator (its targets).
        target_period: the shortest segment (s, > 0).
        gain: the LQR state weight (input weight 1, > 0).
        inset: the share of the box kept clear at each side ([0, 0.5)).
        integral: integral action on y - y_d, as a multiple of the LQR's position gain
            per second (0: none); its offset is clamped at ``HOLD_BOUND`` position gains
            times the box's range, whatever the integral's gain.

    Raises:
        ValueError: for a relative degree other than 2, or a bad setting.
    """

    def __init__(
        self,
        reference: ReferenceModel,
        y_low: np.ndarray,
        y_high: np.ndarray,
        rate_limit: float,
        rng: np.random.Generator,
        target_period: float = 2.0,
        gain: float = 10.0,
        inset: float = 0.1,
        integral: float = 1.0,
    ):
        if set(reference.relative_degree) != {2}:
            raise ValueError(
                f"the exploratory motion follows outputs of relative degree 2 (y = q), got "
                f"{reference.relative_degree}"
            )
        self._period = checks.positive("robot.target_period", target_period, "s")
        self._rate = 0.8 * checks.positive("rate_limit", rate_limit)
        low, high = np.asarray(y_low, float), np.asarray(y_high, float)
        margin = (high - low) * float(inset)
        self._low, self._high = low + margin, high - margin
        self._rng = rng
        self._K = LqrTrackingLaw(reference, gain, 1.0).K
        # Integral action on y - y_d (gain ``integral`` x the LQR's position gain, per s):
        # the law's own model error would otherwise hold the arm off its targets.
        self._integral_gain = float(integral) * np.diag(self._K[:, 0::2])
        self._dt = reference.dt
        self._integral = np.zeros(len(low))
        # The offset, integral x position gain x the integral, is bounded at HOLD_BOUND
        # position gains times the box's range whatever ``integral`` is (none: kept at 0).
        self._integral_bound = (HOLD_BOUND / integral if integral > 0 else 0.0) * (high - low)
        self._segment: tuple[float, float, np.ndarray, np.ndarray] | None = None

    @property
    def centre(self) -> np.ndarray:
        return 0.5 * (self._low + self._high)

    def shortest_duration(self, start: np.ndarray, target: np.ndarray) -> float:
        """The shortest segment from ``start`` to ``target`` whose peak rate is within
        0.8 of X's rate range (s)."""
        return PEAK_RATE * float(np.max(np.abs(target - start))) / self._rate

    def _start_segment(self, t: float, start: np.ndarray, target: np.ndarray) -> None:
        target, duration = self._next_segment(start, target)
        self._segment = (t, duration, start, target)

    def _next_segment(self, start: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, float]:
        """The segment from ``start``: here to the drawn ``target``, in at least
        ``target_period`` s (a subclass may choose another)."""
        return target, max(self._period, self.shortest_duration(start, target))

    def recentre(self, t: float, y: np.ndarray) -> None:
        """Go from ``y`` to the box's centre, starting at ``t`` (unless already on the way:
        restarting the segment at every step outside X would move y_d with y, and the
        feedback would vanish).

        To the centre, not to X's nearest part: measured on the stand-in with targets
        drawn in the whole box, joints sent back only to 10 % inside X's range (the others
        on to new targets) spread the positions further, but the arm spent 29 % of its
        time outside X's joint range (against 12 % going back to the centre) and the
        fallback took 907 commands' corrections (against 21)."""
        if self._segment is not None:
            start_time, duration, _, target = self._segment
            if np.array_equal(target, self.centre) and t < start_time + duration:
                return
        y, centre = np.asarray(y, float), self.centre
        duration = max(self._period, self.shortest_duration(y, centre))
        self._segment = (t, duration, y, centre)

    def restart(self) -> None:
        """Forget the segment and the integral (the robot's clock was re-synchronised): the
        next call starts a new segment from where the outputs are."""
        self._segment = None
        self._integral[:] = 0.0

    def desired(self, t: float, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """y_d, y_d', y_d'' at robot time ``t`` (a first call, or a call after the segment
        ended, starts a new segment from ``y`` or from the old target)."""
        if self._segment is None:
            self._start_segment(t, np.asarray(y, float), self._draw())
        start_time, duration, start, target = self._segment
        if t >= start_time + duration:
            begin = target if t < start_time + duration + self._period else np.asarray(y, float)
            self._start_segment(t, begin, self._draw())
            start_time, duration, start, target = self._segment
        s, ds, dds = minimum_jerk((t - start_time) / duration)
        travel = target - start
        return start + travel * s, travel * ds / duration, travel * dds / duration**2

    def _draw(self) -> np.ndarray:
        return self._rng.uniform(self._low, self._high)

    def virtual_input(self, t: float, xi: np.ndarray) -> np.ndarray:
        """v = y_d''(t) - K (xi - xi_d(t)) - k_i int (y - y_d), xi stacked per output as
        (y_j, y_j'): the sum of :meth:`virtual_input_parts`."""
        tracking, hold = self.virtual_input_parts(t, xi)
        return tracking + hold

    def virtual_input_parts(self, t: float, xi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(y_d''(t) - K (xi - xi_d(t)), -k_i int (y - y_d)): the acceleration the motion
        asks for, and the integral action's offset that holds the targets against the
        law's model error (a caller may apply the second outside the learned correction's
        argument: it is the model error's share, not an acceleration the arm makes)."""
        y = xi[0::2]
        y_d, rate_d, accel_d = self.desired(t, y)
        xi_d = np.empty_like(xi)
        xi_d[0::2], xi_d[1::2] = y_d, rate_d
        bound, integral = self._integral_bound, self._integral + (y - y_d) * self._dt
        self._integral = np.minimum(np.maximum(integral, -bound), bound)  # np.clip's, cheaper
        return accel_d - self._K @ (xi - xi_d), -self._integral_gain * self._integral
