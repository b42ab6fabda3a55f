"""Helpers of the tests that run a script or a command in a fresh process."""

import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_script(args, cwd, timeout: float = 600, env=None) -> str:
    """Run ``args`` in ``cwd``; its standard output, after checking that it exited 0 (the
    failure shows the ends of both outputs)."""
    result = subprocess.run(args, cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)
    assert result.returncode == 0, (
        f"{args} failed:\n{result.stdout[-2000:]}\n{result.stderr[-4000:]}"
    )
    return result.stdout


def printed_figures(args, cwd, timeout: float = 600) -> dict[str, str]:
    """Run ``python ARGS`` in ``cwd``: every line it prints is ``name: value`` (checked);
    the figures by name."""
    out = run_script([sys.executable, *args], cwd, timeout)
    lines = [line for line in out.splitlines() if line.strip()]
    assert lines and all(re.fullmatch(r"[a-z0-9_.]+: \S+", line) for line in lines), out
    return dict(line.split(": ", 1) for line in lines)


def bench_figures(script: str, *args: str, cwd, timeout: float = 600) -> dict[str, str]:
    """:func:`printed_figures` of ``bench/<script>`` run with ``args``."""
    return printed_figures([str(ROOT / "bench" / script), *args], cwd, timeout)


def env_with_module(folder: Path, name: str, source: str) -> dict[str, str]:
    """The environment of a process in which ``import name`` runs ``source`` (a module
    written to ``folder``, ahead of this interpreter's path)."""
    folder.mkdir()
    (folder / f"{name}.py").write_text(source)
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(folder), *sys.path])}
