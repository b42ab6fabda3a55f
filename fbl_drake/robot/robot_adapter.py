"""What a robot protocol must say: its messages to a state x and from an input u."""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np


class MessageRefused(ValueError):
    """A message that is refused (and counted): the reason names the bad field and value.

    Args:
        reason: what is wrong, naming the field, what was expected and what came.
        kind: the refusal's class for counting (``size``, ``non-finite``, ``limit``,
            ``stale``).
    """

    def __init__(self, reason: str, kind: str = "malformed"):
        super().__init__(reason)
        self.kind = kind


def checked_vector(field: str, values, size: int, limits: np.ndarray | None = None) -> np.ndarray:
    """``values`` as a float array of ``size`` finite entries (within ``limits`` if given).

    Raises:
        MessageRefused: naming ``field``, what was expected and what came.
    """
    array = np.asarray(values, dtype=float)
    if array.shape != (size,):
        raise MessageRefused(f"{field} has {array.size} entries, expected {size}", "size")
    bad = ~np.isfinite(array)
    if bad.any():
        raise MessageRefused(
            f"{field}[{int(np.argmax(bad))}] is {array[bad][0]}, expected finite", "non-finite"
        )
    if limits is not None:
        over = np.abs(array) > limits * (1 + 1e-9)
        if over.any():
            i = int(np.argmax(over))
            raise MessageRefused(
                f"{field}[{i}] = {array[i]:.6g} is beyond the effort limit +-{limits[i]:g}",
                "limit",
            )
    return array


@dataclass(frozen=True)
class RobotStatus:
    """One status message, decoded.

    Attributes:
        time: the robot's clock (s).
        x: the state (q, q') the message reports.
        torque: the torque the robot applies (what its driver reports), or None.
    """

    time: float
    x: np.ndarray
    torque: np.ndarray | None = None


class RobotAdapter(abc.ABC):
    """A robot protocol: status message -> :class:`RobotStatus`, input u -> command message.

    A second protocol is one subclass: its message classes (LCM types with ``encode`` and
    ``decode``) and these two methods; the rollout worker, ``fbl_drake control`` and the
    LCM log do the rest. Decoding checks what it reads and raises :class:`MessageRefused`
    (the caller counts it and goes on).

    Attributes:
        num_states: size of x.
        num_inputs: size of u.
    """

    num_states: int
    num_inputs: int

    @abc.abstractmethod
    def decode_status(self, data: bytes) -> RobotStatus:
        """The status in ``data``.

        Raises:
            MessageRefused: a malformed message (wrong sizes, non-finite values).
        """

    @abc.abstractmethod
    def encode_command(self, time: float, u: np.ndarray) -> bytes:
        """The command message applying input ``u``, stamped with the robot time ``time``
        of the status it answers."""
