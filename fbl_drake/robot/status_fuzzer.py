"""Malformed statuses published between a robot's real ones: a check that a learner's
boundary refuses them all and learns from none."""

from __future__ import annotations

import struct
import threading
from collections import Counter, deque

import lcm
import numpy as np
from drake import lcmt_iiwa_status

from fbl_drake.robot.robot_link import subscribe

#: What the fuzzer sends, each made from the latest real status (or an earlier one).
FUZZ_KINDS = (
    "truncated",  # cut short at a random length
    "bit-flip",  # one to three bits flipped, anywhere but the time stamp
    "random-bytes",  # bytes of a random length and value
    "wrong-size",  # 6 or 8 joints, the arrays to match
    "non-finite",  # one entry NaN or infinite
    "extreme",  # a position, rate or torque far beyond the description
    "duplicated",  # the latest real status again
    "reordered",  # an earlier real status
    "far-future",  # the latest real status, 1,000 s to 11 days ahead
)
#: utime's place in an encoded ``lcmt_iiwa_status``: after the 8-byte fingerprint.
_UTIME_BYTES = slice(8, 16)
_ARRAYS = (
    "joint_position_measured",
    "joint_velocity_estimated",
    "joint_position_commanded",
    "joint_position_ipo",
    "joint_torque_measured",
    "joint_torque_commanded",
    "joint_torque_external",
)


class StatusFuzzer:
    """Answers each real status on ``channel`` with ``per_status`` malformed ones, of kinds
    drawn in turn from :data:`FUZZ_KINDS`, until ``count`` have been sent; in a thread of
    its own (:meth:`start`, :meth:`stop`).

    Each malformed status is made from the latest real status (the fuzzer handles every
    status that has arrived before it answers, so a loaded machine does not make it answer
    old ones), so it reaches a listener after that one: one that happens to be plausible
    still carries a time already seen.
    The bytes of every message sent are kept (:attr:`sent`), so that a listener's log can
    tell the fuzzer's messages from the robot's.

    Args:
        url: the LCM bus.
        channel: the status channel.
        count: how many to send in all.
        rng: the generator of every choice.
        per_status: malformed statuses per real one.
    """

    def __init__(
        self,
        url: str,
        channel: str,
        count: int,
        rng: np.random.Generator,
        per_status: int = 2,
    ):
        self._lcm, self._channel = lcm.LCM(url), channel
        self._count, self._rng, self._per_status = int(count), rng, int(per_status)
        self.sent: dict[bytes, str] = {}
        self.kinds: Counter[str] = Counter()
        self._history: deque[bytes] = deque(maxlen=50)
        self._owed = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        subscribe(self._lcm, url, channel, self._on_status, 1000)

    @property
    def done(self) -> bool:
        return sum(self.kinds.values()) >= self._count

    def start(self) -> StatusFuzzer:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(10)

    def _run(self) -> None:
        while not self._stop.is_set() and not self.done:
            if self._lcm.handle_timeout(50) <= 0:
                continue
            while self._lcm.handle_timeout(0) > 0:  # everything that has arrived
                pass
            latest, owed, self._owed = self._history[-1], self._owed, 0
            for _ in range(owed):
                if self.done:
                    return
                kind = FUZZ_KINDS[sum(self.kinds.values()) % len(FUZZ_KINDS)]
                message = self._make(kind, latest)
                self.sent.setdefault(message, kind)
                self.kinds[kind] += 1
                self._lcm.publish(self._channel, message)

    def _on_status(self, channel: str, data: bytes) -> None:
        if data in self.sent:  # one of ours, heard back
            return
        self._history.append(data)
        self._owed += self._per_status

    def _make(self, kind: str, data: bytes) -> bytes:
        rng = self._rng
        if kind == "truncated":
            return data[: int(rng.integers(0, len(data)))]
        if kind == "bit-flip":
            flipped = bytearray(data)
            places = [
                i for i in range(len(data)) if not _UTIME_BYTES.start <= i < _UTIME_BYTES.stop
            ]
            for i in rng.choice(places, size=int(rng.integers(1, 4)), replace=False):
                flipped[i] ^= 1 << int(rng.integers(0, 8))
            return bytes(flipped)
        if kind == "random-bytes":
            return rng.bytes(int(rng.integers(1, 2 * len(data))))
        if kind == "duplicated":
            return data
        if kind == "reordered":
            return self._history[int(rng.integers(0, len(self._history)))]
        message = lcmt_iiwa_status.decode(data)
        if kind == "far-future":
            message.utime += int(1e6 * 10 ** rng.uniform(3, 6))
        elif kind == "wrong-size":
            joints = int(rng.choice([6, 8]))
            message.num_joints = joints
            for name in _ARRAYS:
                values = list(getattr(message, name))
                setattr(message, name, (values + values)[:joints])
        elif kind == "non-finite":
            name = _ARRAYS[int(rng.choice([0, 1, 4]))]
            values = list(getattr(message, name))
            values[int(rng.integers(0, len(values)))] = float(rng.choice([np.nan, np.inf, -np.inf]))
            setattr(message, name, values)
        elif kind == "extreme":
            name, size = [(_ARRAYS[0], 1e3), (_ARRAYS[1], 1e9), (_ARRAYS[4], 1e6)][
                int(rng.integers(0, 3))
            ]
            values = list(getattr(message, name))
            values[int(rng.integers(0, len(values)))] = float(rng.choice([-size, size]))
            setattr(message, name, values)
        try:
            return message.encode()
        except (struct.error, ValueError, OverflowError):  # pragma: no cover - a bad draw
            return data[:10]


def split_log(path, channel: str, sent: dict[bytes, str]) -> tuple[list[bytes], Counter[str], int]:
    """A listener's LCM log of ``channel``: (the robot's distinct statuses in the order
    first heard, the fuzzer's other messages counted by kind, all the messages heard).
    The fuzzer's duplicates and reorderings are the robot's own bytes: they count as the
    robot's, once."""
    robot, fuzz, heard, total = [], Counter(), set(), 0
    for event in lcm.EventLog(str(path), "r"):
        if event.channel != channel:
            continue
        total += 1
        data = bytes(event.data)
        kind = sent.get(data)
        if kind is None or kind in ("duplicated", "reordered"):
            if data not in heard:
                robot.append(data)
                heard.add(data)
        else:
            fuzz[kind] += 1
    return robot, fuzz, total


def learned_from_fuzz(transitions: dict[str, np.ndarray], robot: list[bytes]) -> int:
    """Transitions (``read_transitions``) whose x or x_next is no state a robot's status
    (``robot``, encoded ``lcmt_iiwa_status``) reported."""
    states = set()
    for data in robot:
        message = lcmt_iiwa_status.decode(data)
        x = np.r_[message.joint_position_measured, message.joint_velocity_estimated]
        states.add(x.tobytes())
    return sum(
        x.tobytes() not in states or x_next.tobytes() not in states
        for x, x_next in zip(transitions["x"], transitions["x_next"], strict=True)
    )
