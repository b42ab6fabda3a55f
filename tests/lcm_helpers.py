"""LCM in tests: a URL of the test's own, the stand-in robot as a real subprocess, and a
client that reads its channels and sends commands (a helper of the robot tests)."""

import contextlib
import itertools
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import lcm
import numpy as np
from drake import lcmt_drake_signal, lcmt_iiwa_command, lcmt_iiwa_status
from process_tree import descendants

ROOT = Path(__file__).resolve().parents[1]
_COUNTER = itertools.count()
#: Waits on a condition give up after this long (s of wall time): generous, for a loaded
#: machine; a passing test waits only as long as the condition takes.
TIMEOUT = 60.0


def unique_lcm_url() -> str:
    """A multicast LCM URL no other test (of this run or of another process on the
    machine) uses: the port from this process's id and a counter, in 20000-32699, below
    Linux's ephemeral ports (32768-60999: a UDP socket some process was given there holds
    its port without sharing it, and LCM's bind on it fails); ``ttl=0`` keeps it on this
    machine."""
    port = 20000 + (os.getpid() % 254) * 50 + next(_COUNTER) % 50
    return f"udpm://239.255.76.67:{port}?ttl=0"


def wait_until(condition, timeout: float = TIMEOUT, poll=None, what: str = "the condition"):
    """Call ``poll()`` (if given) until ``condition()`` is true; AssertionError after
    ``timeout`` s of wall time."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        if poll is not None:
            poll()
        else:
            time.sleep(0.005)


class StandIn:
    """``python -m fbl_drake robot arm --lcm URL ARGS...`` as a subprocess, its stderr
    collected line by line (a thread reads it, so the pipe never fills)."""

    def __init__(self, url: str, *args: str):
        self.url = url
        self.lines: list[str] = []
        self.process = subprocess.Popen(
            [sys.executable, "-m", "fbl_drake", "robot", "arm", "--lcm", url, *args],
            cwd=ROOT,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.process.stderr:
            self.lines.append(line.rstrip("\n"))

    def has_line(self, text: str) -> bool:
        return any(text in line for line in self.lines)

    def wait_for_line(self, text: str, timeout: float = TIMEOUT) -> str:
        """The first stderr line containing ``text`` (AssertionError if none comes, or if
        the process ends first)."""

        def found():
            if self.process.poll() is not None:
                self._reader.join(5)
                if not self.has_line(text):
                    raise AssertionError(
                        f"the stand-in ended (exit {self.process.returncode}) without a "
                        f"line containing {text!r}; stderr:\n" + "\n".join(self.lines)
                    )
            return self.has_line(text)

        wait_until(found, timeout, what=f"a stand-in line containing {text!r}")
        return next(line for line in self.lines if text in line)

    def stop(self, signum: int = signal.SIGTERM, timeout: float = 30.0) -> int:
        """Send ``signum``, wait (SIGKILL after ``timeout`` s), check that no process is
        left; return the exit code."""
        below = descendants(self.process.pid)
        if self.process.poll() is None:
            self.process.send_signal(signum)
            try:
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout)
        self._reader.join(timeout)
        left = [pid for pid in below if Path(f"/proc/{pid}").exists()]
        assert left == [], f"processes left from the stand-in: {left}"
        return self.process.returncode


@contextlib.contextmanager
def running_stand_in(*args: str, url: str | None = None):
    """The stand-in on its own URL (:func:`unique_lcm_url`), its ready line seen; at exit
    stopped by SIGTERM (SIGKILL if it hangs), with no process left."""
    stand_in = StandIn(url or unique_lcm_url(), *args)
    try:
        stand_in.wait_for_line("stand-in arm on ")
        yield stand_in
    finally:
        stand_in.stop()


class ArmClient:
    """The learner's end of the iiwa protocol in a test: every status and driver-state
    message kept (decoded), commands sent."""

    def __init__(self, url: str, status="IIWA_STATUS", command="IIWA_COMMAND", driver=None):
        # The lcm package's bus: a DrakeLcm subscription keeps only the latest message, so
        # a test process busy for more than 5 ms would lose statuses.
        self.lcm = lcm.LCM(url)
        self.command_channel = command
        self.statuses: list[lcmt_iiwa_status] = []
        #: When each status was handled (``time.monotonic()``, s).
        self.arrivals: list[float] = []
        self.driver: list[dict[str, float]] = []
        self.lcm.subscribe(status, lambda _, data: self._on_status(data)).set_queue_capacity(
            100_000
        )
        self.lcm.subscribe(
            driver or "IIWA_DRIVER_STATE", lambda _, data: self._on_driver(data)
        ).set_queue_capacity(100_000)

    def _on_status(self, data: bytes) -> None:
        self.arrivals.append(time.monotonic())
        self.statuses.append(lcmt_iiwa_status.decode(data))

    def _on_driver(self, data: bytes) -> None:
        message = lcmt_drake_signal.decode(data)
        self.driver.append(dict(zip(message.coord, message.val, strict=True)))

    def handle(self, timeout_ms: int = 5) -> None:
        if self.lcm.handle_timeout(timeout_ms) > 0:
            while self.lcm.handle_timeout(0) > 0:
                pass

    def wait(self, condition, what: str, timeout: float = TIMEOUT) -> None:
        """Handle messages until ``condition()``."""
        wait_until(condition, timeout, poll=self.handle, what=what)

    def last_driver(self, name: str) -> float:
        return self.driver[-1][name] if self.driver else float("nan")

    def send(self, torque, utime: int, num_joints: int = 0, num_torques: int | None = None):
        """One ``lcmt_iiwa_command``, as the learner's adapter writes it by default."""
        message = lcmt_iiwa_command()
        message.utime = int(utime)
        message.num_joints = num_joints
        message.joint_position = [0.0] * num_joints
        torque = [float(t) for t in torque]
        message.num_torques = len(torque) if num_torques is None else num_torques
        message.joint_torque = torque
        self.lcm.publish(self.command_channel, message.encode())

    def answer(self, torque, until, what: str, timeout: float = TIMEOUT) -> None:
        """Answer each new status with ``torque`` (stamped with its utime) until
        ``until()``."""
        answered = [len(self.statuses)]

        def poll():
            self.handle(2)
            if len(self.statuses) > answered[0]:
                answered[0] = len(self.statuses)
                self.send(torque, self.statuses[-1].utime)

        wait_until(until, timeout, poll=poll, what=what)


def as_array(values) -> np.ndarray:
    return np.asarray(values, dtype=float)
