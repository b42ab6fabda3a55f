"""The robot's clock as the learner believes it: moved only by statuses that agree."""

from __future__ import annotations

from dataclasses import dataclass

#: Status times closer than this are the same instant (s; utime is in microseconds).
TIME_TOLERANCE = 1e-6
#: A status this little before the last accepted one is a replay of the recent past (a
#: duplicate, or one delivered out of order): refused as stale and never a candidate
#: clock (s of robot time). A driver that restarts starts again much further back.
REPLAY_HORIZON = 10.0
#: Candidate clocks kept at once while (re-)synchronising: the robot's own statuses form
#: one; stray statuses start others, which are dropped oldest first.
CANDIDATES = 4


@dataclass
class _Chain:
    """Statuses that agree with each other: the last one's robot time and the earliest wall
    time it can have arrived at."""

    time: float
    earliest: float
    count: int = 1


class RobotClock:
    """Which status times to believe.

    Once synchronised, a status is accepted when its time lies after the last accepted one
    and at most ``window`` ahead of it, plus ``max_rate`` times the wall time since that
    one can have arrived (a learner that handled no message for a minute, fitting, sees
    the robot's clock a minute on; a single status 1,000 s ahead of the last is refused and
    does not move the clock). A status at most :data:`REPLAY_HORIZON` s before the last
    accepted one is a replay (stale). Other statuses that are not accepted form candidate
    chains, each status extending the chain it agrees with
    (after its last, within the same allowance) or starting one; a chain of ``resync``
    statuses becomes the clock, and every accepted status clears the chains. So the clock
    synchronises on the robot's first ``resync`` statuses, and again after a driver
    restart (its clock back at zero, or far on): several consistent statuses in a row.

    Args:
        window: how far a status may be ahead of the last accepted one at once (s of
            robot time, > 0): a few status periods.
        max_rate: robot seconds per wall second the clock may advance by while no status
            is accepted (> 0; 1 for a real robot, more for a simulated one run faster).
        resync: consistent statuses that (re-)synchronise the clock (>= 2: one status
            alone never moves it).
    """

    def __init__(self, window: float, max_rate: float, resync: int):
        self.window, self.max_rate, self.resync = float(window), float(max_rate), int(resync)
        self._last: _Chain | None = None
        self._chains: list[_Chain] = []
        #: Re-synchronisations after the first synchronisation.
        self.resyncs = 0

    @property
    def synchronised(self) -> bool:
        return self._last is not None

    @property
    def time(self) -> float | None:
        """The last accepted status's time (s), or None before the first."""
        return None if self._last is None else self._last.time

    def _agrees(self, chain: _Chain, time: float, arrived: float) -> bool:
        ahead = self.window + self.max_rate * max(arrived - chain.earliest, 0.0)
        return chain.time + TIME_TOLERANCE < time <= chain.time + ahead + TIME_TOLERANCE

    def admit(self, time: float, arrived: float, earliest: float | None = None) -> str:
        """The verdict on a status of robot time ``time`` (s) handled at wall time
        ``arrived`` (s), which reached the bus no earlier than ``earliest`` (the end of the
        previous poll of the bus; default ``arrived``): ``accept``, ``resync`` (accepted:
        the clock now follows this status's chain), ``unsynchronised`` (no chain of
        ``resync`` yet), ``stale`` (at or before the last accepted time) or ``time-jump``
        (too far ahead)."""
        earliest = arrived if earliest is None else min(earliest, arrived)
        last = self._last
        if last is not None and self._agrees(last, time, arrived):
            last.time, last.earliest, last.count = time, earliest, last.count + 1
            self._chains.clear()
            return "accept"
        if last is not None and last.time - REPLAY_HORIZON <= time <= last.time + TIME_TOLERANCE:
            return "stale"
        chain = next((c for c in self._chains if self._agrees(c, time, arrived)), None)
        if chain is None:
            chain = _Chain(time, earliest)
            self._chains.append(chain)
            del self._chains[:-CANDIDATES]
        else:
            chain.time, chain.earliest, chain.count = time, earliest, chain.count + 1
        if chain.count >= self.resync:
            self.resyncs += last is not None
            self._last, self._chains = chain, []
            return "resync" if last is not None else "accept"
        if last is None:
            return "unsynchronised"
        return "stale" if time <= last.time + TIME_TOLERANCE else "time-jump"
