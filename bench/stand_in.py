"""How fast the stand-in robot (``python -m fbl_drake robot arm``) keeps up (docs/robot.md).

For each target real-time rate R (``--rates``, 0: as fast as it goes) and each load it
starts the stand-in as a process on its own LCM URL for ``--wall`` s of wall time (R x
that of robot time), with status publishing, and this process as the learner:

- ``hold``: no commands (the watchdog's hold, its inverse dynamics at every plant step);
- ``learner``: one command answering each status (as a learner does);
- ``flood``: commands answering the latest status as fast as this process sends them.

It prints ``achieved_rate_<load>_<R>`` (robot s per wall s, from the stand-in's summary),
``behind_lines_<load>_<R>`` (its "cannot keep up" lines), ``commands_per_s_<load>_<R>``
(wall) and ``fastest_rate_<load>``: the highest R at which the achieved rate was >= 0.9 R.

    python bench/stand_in.py                         # rates 1 2 5 10 20 0, 3 s each
    python bench/stand_in.py --rates 5 --loads hold  # one cell
    python bench/stand_in.py --smoke                 # one short cell, to check it runs
"""

import argparse
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

from drake import lcmt_iiwa_command, lcmt_iiwa_status
from pydrake.lcm import DrakeLcm
from reference_loop import ReferenceLoop

from fbl_drake.experiments.train_job import format_figures

ROOT = Path(__file__).resolve().parents[1]
LOADS = ("hold", "learner", "flood")


def _command(torque, utime: int) -> bytes:
    message = lcmt_iiwa_command()
    message.utime, message.num_joints, message.joint_position = utime, 0, []
    message.num_torques, message.joint_torque = len(torque), list(torque)
    return message.encode()


def run_cell(rate: float, load: str, wall: float, port: int) -> dict[str, float]:
    """One stand-in run; its figures."""
    url = f"udpm://239.255.76.67:{port}?ttl=0"
    duration = (rate or 20.0) * wall
    process = subprocess.Popen(
        [sys.executable, "-m", "fbl_drake", "robot", "arm", "--lcm", url, "--realtime-rate",
         str(rate), "--duration", str(duration)],
        cwd=ROOT, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    lines = [process.stderr.readline()]
    lcm, statuses = DrakeLcm(url), []
    lcm.Subscribe("IIWA_STATUS", lambda data: statuses.append(lcmt_iiwa_status.decode(data)))
    sent, answered, start = 0, 0, time.monotonic()
    while process.poll() is None and time.monotonic() - start < 10 * wall + 60:
        lcm.HandleSubscriptions(0 if load == "flood" else 1)
        if not statuses or load == "hold":
            continue
        if load == "flood" or len(statuses) > answered:
            answered = len(statuses)
            hold = statuses[0].joint_torque_commanded
            lcm.Publish("IIWA_COMMAND", _command(hold, statuses[-1].utime))
            sent += 1
    elapsed = time.monotonic() - start
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
    lines += process.stderr.read().splitlines()
    process.wait(30)
    achieved = re.search(r"achieved real-time rate ([0-9.e+]+)", lines[-1])
    return {
        f"achieved_rate_{load}_{rate:g}": float(achieved.group(1)) if achieved else float("nan"),
        f"behind_lines_{load}_{rate:g}": sum("cannot keep up" in line for line in lines),
        f"commands_per_s_{load}_{rate:g}": sent / elapsed,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rates", type=float, nargs="+", default=[1, 2, 5, 10, 20, 0])
    parser.add_argument("--loads", nargs="+", choices=LOADS, default=list(LOADS))
    parser.add_argument("--wall", type=float, default=3.0, help="wall s per cell")
    parser.add_argument("--smoke", action="store_true", help="rate 5, the learner, 0.5 s")
    args = parser.parse_args()
    if args.smoke:
        args.rates, args.loads, args.wall = [5.0], ["learner"], 0.5
    reference_loop = ReferenceLoop().start()
    port = 20000 + (os.getpid() % 4000) * 10
    for load in args.loads:
        fastest = 0.0
        for i, rate in enumerate(args.rates):
            figures = run_cell(rate, load, args.wall, port + i % 10)
            print(format_figures(figures), flush=True)
            if rate > 0 and figures[f"achieved_rate_{load}_{rate:g}"] >= 0.9 * rate:
                fastest = max(fastest, rate)
        print(format_figures({f"fastest_rate_{load}": fastest}), flush=True)
    reference_loop.finish()


if __name__ == "__main__":
    main()
