"""One engine run of a rendered deck, timed by its CPU: shared by the bench scripts beside it."""

from __future__ import annotations

import re
import resource
import subprocess
from pathlib import Path

#: The engine's line after each ``run``: loop wall time, steps, atoms.
LOOP = re.compile(r"Loop time of ([0-9.eE+-]+) on \d+ procs for (\d+) steps with (\d+) atoms")


def run_deck(run: Path, engine: str) -> tuple[float, str]:
    """Run ``run/deck.lmp`` with one engine process, its screen to ``log.screen``.

    Returns the engine's CPU time (s, user + system, from ``getrusage`` of the children: other
    jobs on the machine do not count in it) and the screen text. Exits the script if the engine
    failed."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    with open(run / "log.screen", "w") as screen:
        proc = subprocess.run([engine, "-in", "deck.lmp", "-log", "log.liggghts"], cwd=run, stdout=screen,
                              stderr=subprocess.STDOUT)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"{run}: the engine failed (exit {proc.returncode}), see {run / 'log.screen'}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return cpu, (run / "log.screen").read_text()
