"""The one place where a robot's status messages are read: nothing in them is trusted."""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from fbl_drake.robot.robot_adapter import MessageRefused, RobotAdapter, RobotStatus
from fbl_drake.robot.robot_clock import RobotClock
from fbl_drake.robot.robot_config import RobotConfig

#: The kinds a status is refused for, in the order they are checked.
REFUSAL_KINDS = (
    "undecodable",  # not a message of the adapter's type (cut short, another fingerprint)
    "size",  # a field with the wrong number of entries
    "non-finite",  # NaN or infinity
    "position",  # a joint beyond its limits by more than robot.position_tolerance
    "rate",  # a joint rate beyond robot.rate_factor x its velocity limit
    "torque",  # a measured torque beyond the effort limit
    "stale",  # a time at or before the last accepted status's
    "time-jump",  # a time too far ahead of the last accepted status's
)


@dataclass(frozen=True)
class RobotLimits:
    """What the robot's own description says a status can hold.

    Attributes:
        joint_range: (lower, upper) joint position limits (rad), or None.
        max_rate: joint velocity limits (rad/s, > 0), or None.
        max_effort: joint effort limits (N m, > 0), or None.
    """

    joint_range: tuple[np.ndarray, np.ndarray] | None = None
    max_rate: np.ndarray | None = None
    max_effort: np.ndarray | None = None

    @classmethod
    def of(cls, factory) -> RobotLimits:
        """The limits of a plant family (its ``position_limits``, ``velocity_limits`` and
        ``effort_limits``)."""
        position = getattr(factory, "position_limits", None)
        if position is not None:
            position = (np.asarray(position[0], float), np.asarray(position[1], float))
        velocity = getattr(factory, "velocity_limits", None)
        effort = getattr(factory, "effort_limits", None)
        return cls(
            position,
            None if velocity is None else np.asarray(velocity, float),
            None if effort is None else np.asarray(effort, float),
        )


class StatusGuard:
    """Bytes from the robot -> a :class:`RobotStatus` to learn from, or a counted refusal.

    Every status goes through :meth:`admit`, which never raises: the adapter decodes it
    (any exception it raises on the bytes, ``struct.error`` of a message cut short
    included, is a refusal of kind ``undecodable``); the adapter's own checks (sizes,
    finiteness) come next; then plausibility against the description
    (:class:`RobotLimits`): joint positions within the limits plus
    ``robot.position_tolerance``, rates within ``robot.rate_factor`` times the velocity
    limits, measured torques within the effort limits; last the time, through a
    :class:`RobotClock` (``robot.clock_window``, ``robot.max_clock_rate``,
    ``robot.clock_resync``), so that the content of a status is judged before its time.
    Refusals are counted by kind (:data:`REFUSAL_KINDS`) in :attr:`refusals`; the first
    ten of each kind, then every hundredth, are named on ``log``. A re-synchronised clock
    (a driver that restarted) is said on ``log`` every time.

    Args:
        adapter: the robot's protocol.
        limits: the robot's description.
        config: ``robot.*`` (tolerances and the clock's settings).
        log: where refusals and re-synchronisations are named.
    """

    def __init__(
        self,
        adapter: RobotAdapter,
        limits: RobotLimits,
        config: RobotConfig,
        log: Callable[[str], None],
    ):
        self.adapter, self.limits, self._log = adapter, limits, log
        self._tolerance = config.position_tolerance
        self._rate = None if limits.max_rate is None else config.rate_factor * limits.max_rate
        # The bounds each status is checked against, computed once.
        self._positions = None
        if limits.joint_range is not None:
            low, high = (np.asarray(limit, float) for limit in limits.joint_range)
            self._positions = (low - self._tolerance, high + self._tolerance)
        self._effort = None
        if limits.max_effort is not None:
            self._effort = np.asarray(limits.max_effort, float) * (1 + 1e-9)
        self.clock = RobotClock(config.clock_window, config.max_clock_rate, config.clock_resync)
        self.refusals: Counter[str] = Counter({kind: 0 for kind in REFUSAL_KINDS})
        self.accepted = 0

    @property
    def refused(self) -> int:
        return sum(self.refusals.values())

    def admit(
        self, data: bytes, arrived: float, earliest: float | None = None
    ) -> tuple[RobotStatus | None, bool]:
        """(the status, whether it re-synchronised the clock), or (None, False) for a
        status refused or not yet believed (the clock synchronising)."""
        try:
            status = self._decode(data)
        except MessageRefused as error:
            self._refuse(str(error), error.kind)
            return None, False
        verdict = self.clock.admit(status.time, arrived, earliest)
        if verdict == "unsynchronised":
            return None, False
        if verdict in ("stale", "time-jump"):
            last = self.clock.time
            what = "not after" if verdict == "stale" else "too far ahead of"
            self._refuse(
                f"status time {status.time:.6f} s is {what} the last accepted one ({last:.6f} s)",
                verdict,
            )
            return None, False
        if verdict == "resync":
            self._log(
                f"the robot's clock moved to {status.time:.6f} s and "
                f"{self.clock.resync} statuses in a row agree: re-synchronised (a driver "
                f"that restarted?); re-synchronisation {self.clock.resyncs}"
            )
        self.accepted += 1
        return status, verdict == "resync"

    def _decode(self, data: bytes) -> RobotStatus:
        try:
            status = self.adapter.decode_status(data)
        except MessageRefused:
            raise
        except Exception as error:  # untrusted bytes: whatever the decoder raises
            raise MessageRefused(
                f"undecodable status ({len(data)} bytes): {type(error).__name__}: {error}",
                "undecodable",
            ) from None
        self._check_plausible(status)
        return status

    def _check_plausible(self, status: RobotStatus) -> None:
        x, limits = np.asarray(status.x, float), self.limits
        if not math.isfinite(status.time):
            raise MessageRefused(f"status time is {status.time}, expected finite", "non-finite")
        if x.shape != (self.adapter.num_states,):
            raise MessageRefused(
                f"status state has {x.size} entries, expected {self.adapter.num_states}", "size"
            )
        if not np.isfinite(x).all():
            raise MessageRefused("status state holds a non-finite value", "non-finite")
        n = len(x) // 2
        q, qd = x[:n], x[n:]
        if self._positions is not None:
            low, high = limits.joint_range
            over = (q < self._positions[0]) | (q > self._positions[1])
            if over.any():
                j = int(np.argmax(over))
                raise MessageRefused(
                    f"joint {j} position {q[j]:.6g} rad is beyond its limits "
                    f"[{low[j]:.4f}, {high[j]:.4f}] by more than robot.position_tolerance "
                    f"{self._tolerance:g} rad",
                    "position",
                )
        if self._rate is not None:
            over = np.abs(qd) > self._rate
            if over.any():
                j = int(np.argmax(over))
                raise MessageRefused(
                    f"joint {j} rate {qd[j]:.6g} rad/s is beyond robot.rate_factor x its "
                    f"velocity limit, {self._rate[j]:g} rad/s",
                    "rate",
                )
        if status.torque is not None and self._effort is not None:
            torque = np.asarray(status.torque, float)
            over = np.abs(torque) > self._effort
            if over.any():
                j = int(np.argmax(over))
                raise MessageRefused(
                    f"joint {j} measured torque {torque[j]:.6g} N m is beyond its effort "
                    f"limit +-{limits.max_effort[j]:g}",
                    "torque",
                )

    def _refuse(self, reason: str, kind: str) -> None:
        self.refusals[kind] += 1
        count = self.refusals[kind]
        if count <= 10 or count % 100 == 0:
            self._log(
                f"refused a status message ({kind}): {reason} ({count} of this kind, "
                f"{self.refused} in all)"
            )
