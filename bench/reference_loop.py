"""The machine's speed, measured beside a benchmark.

These machines differ in speed, and one machine's speed moves during a day. Every
benchmark therefore times a fixed pure-Python loop three times at its start and three
times at its end and prints the median as ``reference_loop_s``; its time figures are read
as multiples of it (``wall_s / reference_loop_s``).

    reference_loop = ReferenceLoop().start()  # times the loop 3 x now
    ...                                  # the benchmark
    reference_loop.finish()              # 3 x again; prints reference_loop_s and its spread
"""

import statistics
import time

from fbl_drake.experiments.train_job import format_figures

#: The loop's length: about a second on the project's 2-core machines.
LOOP_LENGTH = 10_000_000


def time_reference_loop() -> float:
    """Seconds that ``s = 0; for i in range(10_000_000): s += i`` takes once."""
    start = time.perf_counter()
    s = 0
    for i in range(LOOP_LENGTH):
        s += i
    return time.perf_counter() - start


class ReferenceLoop:
    """Times the reference loop three times at a benchmark's start and three at its end,
    and prints ``reference_loop_s`` (the median of the six) and ``reference_loop_spread``
    (the slowest over the fastest)."""

    def __init__(self, repeats: int = 3, emit=None):
        self.repeats = repeats
        self.samples: list[float] = []
        self._emit = emit or (lambda name, value: print(format_figures({name: value}), flush=True))

    def start(self) -> "ReferenceLoop":
        """Times the loop ``repeats`` times (at the benchmark's start)."""
        self.samples += [time_reference_loop() for _ in range(self.repeats)]
        return self

    def finish(self) -> None:
        """Times it ``repeats`` times again and prints the median and the spread."""
        self.samples += [time_reference_loop() for _ in range(self.repeats)]
        self._emit("reference_loop_s", self.seconds)
        self._emit("reference_loop_spread", max(self.samples) / min(self.samples))

    @property
    def seconds(self) -> float:
        """The median of the samples taken so far."""
        return statistics.median(self.samples)
