"""The robot's own motion chosen for what it teaches: each segment picked, among random
candidates, for the most it adds to the basis's Gram matrix of what has been learned from."""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future

import numpy as np

from fbl_drake import checks
from fbl_drake.learning.rollout_requests import sample_unit_ball, step_within_ball
from fbl_drake.linearization.reference_chains import ReferenceModel
from fbl_drake.robot.exploratory_motion import PEAK_RATE, ExploratoryMotion, minimum_jerk

#: Rows of a candidate's predicted path that are scored (its steps, evenly thinned).
SCORED_ROWS = 48

#: Candidates (target, duration) and their predicted (x, v) rows.
Candidates = tuple[list[tuple[np.ndarray, float]], list[tuple[np.ndarray, np.ndarray]]]
#: A chooser: given a function that draws the candidates (called with a function to call
#: before each one, or with none), a Future of (the candidates, the index of the one to
#: take or None when nothing is known to choose by), computed away from the real-time loop.
Chooser = Callable[[Callable[..., Candidates]], Future]


class DesignedMotion(ExploratoryMotion):
    """Minimum-jerk segments like :class:`ExploratoryMotion`'s, each chosen among
    ``candidates`` random ones by ``chooser``, which scores each candidate's predicted
    path. Half the candidates go to a target drawn in the box in a duration drawn between
    the shortest the rate limit allows and ``max(target_period, that)``; the other half
    are sweeps, every joint as far as a peak rate of X's rate range allows in a duration
    drawn in ``[target_period / 2, target_period]`` (a target drawn in the box moves the joint
    with the longest way fast and the others slowly: measured on the stand-in, joint
    rates with a standard deviation of 0.02-0.18 rad/s against X's 0.29).

    The prediction is the path the nominal model predicts: under the nominal law on the
    nominal model the outputs follow the reference model exactly, so the states are the
    segment's (y_d, y_d') at each step and the virtual inputs its y_d'' plus a fixed draw
    from V (the requests' v_k have that distribution), shortened to stay in V's ball as
    the loop's commands are. The choice for the segment after
    this one is asked for as this one starts (it begins at this one's target); the
    candidates are drawn and scored in another thread while the arm moves (with their own
    generator, spawned from ``rng``); if the choice is not ready when needed, a random
    candidate is taken (counted, ``misses``).

    Relative degree 2 per output with x = (y, y') (a joint-space family, y = q).

    Args:
        reference, y_low, y_high, rate_limit, rng: as :class:`ExploratoryMotion`'s.
        chooser: scores candidates (see :data:`Chooser`).
        candidates: how many are drawn for each segment (>= 1).
        v_radius: V's radius (the problem's ``virtual_input_radius``).
        **options: :class:`ExploratoryMotion`'s ``target_period``, ``gain``, ``inset``,
            ``integral``.
    """

    def __init__(
        self,
        reference: ReferenceModel,
        y_low: np.ndarray,
        y_high: np.ndarray,
        rate_limit: float,
        rng: np.random.Generator,
        chooser: Chooser,
        candidates: int = 16,
        v_radius: float = 1.0,
        **options: float,
    ):
        super().__init__(reference, y_low, y_high, rate_limit, rng, **options)
        self._chooser = chooser
        self._count = checks.integer("robot.design_candidates", candidates)
        n = len(self._low)
        self._noise = v_radius * sample_unit_ball(rng, (SCORED_ROWS,), n)
        self._v_radius = float(v_radius)
        self._design_rng = rng.spawn(1)[0]
        self._asked: tuple[np.ndarray, Future] | None = None
        self.choices = self.misses = 0

    def restart(self) -> None:
        super().restart()
        self._asked = None

    def recentre(self, t: float, y: np.ndarray) -> None:
        """As :meth:`ExploratoryMotion.recentre`; the choice of the segment after the way
        back is asked for at once (the one asked before began elsewhere, and would be
        missed: measured on the stand-in with targets in the whole box, 273 of 638
        segments were random for that)."""
        before = self._segment
        super().recentre(t, y)
        if self._segment is not before:
            self._ask(self._segment[3])

    def _next_segment(self, start: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, float]:
        choice = self._answer(start)
        if choice is None:
            self.misses += 1
            choice = self._candidate(start)
        else:
            self.choices += 1
        self._ask(choice[0])
        return choice

    def _answer(self, start: np.ndarray) -> tuple[np.ndarray, float] | None:
        """The choice asked for a segment from ``start``, if it is ready."""
        if self._asked is None:
            return None
        asked_start, future = self._asked
        self._asked = None
        if not (np.array_equal(asked_start, start) and future.done()):
            future.cancel()
            return None
        candidates, index = future.result()
        return None if index is None else candidates[index]

    def _candidate(self, start: np.ndarray, rng: np.random.Generator | None = None, sweep=False):
        """A random segment from ``start``: (target, duration). A target drawn in the box,
        reached in a duration between the shortest the rate limit allows and
        ``max(target_period, that)``; or (``sweep``) a sweep: a duration drawn in
        ``[target_period / 2, target_period]`` and every joint sent 0.75 to 1 of the way
        a peak rate of X's rate range allows in it (each way at random, turned back at the
        box's edge), so that every joint moves fast, not only the one with the longest
        way (the rates of a minimum-jerk segment at that peak have an RMS of 0.64 of it)."""
        rng = self._rng if rng is None else rng
        if sweep:
            duration = float(rng.uniform(0.5 * self._period, self._period))
            peak = self._rate / 0.8  # X's rate range: rates spread as X's
            reach = peak * duration / PEAK_RATE * rng.uniform(0.75, 1.0, len(start))
            target = start + rng.choice((-1.0, 1.0), len(start)) * reach
            target = np.where(
                (target > self._high) | (target < self._low), 2 * start - target, target
            )
            return np.clip(target, self._low, self._high), duration
        target = rng.uniform(self._low, self._high)
        shortest = self.shortest_duration(start, target)
        longest = max(self._period, shortest)
        return target, float(rng.uniform(shortest, longest)) if longest > shortest else shortest

    def candidates(self, start: np.ndarray, pause: Callable[[], None] | None = None) -> Candidates:
        """``candidates`` random segments from ``start`` and their predicted paths (drawn
        with the design's own generator: call it from one thread only), ``pause`` called
        before each."""
        drawn, paths = [], []
        for index in range(self._count):
            if pause is not None:
                pause()
            drawn.append(self._candidate(start, self._design_rng, sweep=index % 2 == 1))
            paths.append(self.predicted_path(start, *drawn[-1]))
        return drawn, paths

    def _ask(self, start: np.ndarray) -> None:
        start = np.array(start, float)
        self._asked = (start, self._chooser(lambda pause=None: self.candidates(start, pause)))

    def predicted_path(
        self, start: np.ndarray, target: np.ndarray, duration: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """(x, v) at up to ``SCORED_ROWS`` evenly spread steps of the segment, as the
        nominal model predicts them: x = (y_d, y_d'), v = y_d'' + a draw from V shortened
        to stay in V's ball (as the robot's loop commands it)."""
        steps = max(1, int(duration / self._dt))
        index = np.unique(np.linspace(0, steps - 1, min(steps, SCORED_ROWS)).astype(int))
        travel = target - start
        profile = np.array([minimum_jerk(k * self._dt / duration) for k in index])
        y = start + np.outer(profile[:, 0], travel)
        rate = np.outer(profile[:, 1], travel) / duration
        accel = np.outer(profile[:, 2], travel) / duration**2
        v = step_within_ball(accel, self._noise[: len(index)], self._v_radius)
        return np.hstack([y, rate]), v
