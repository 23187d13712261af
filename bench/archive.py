"""Keep the small results of analysed runs in git, in the shape of a run folder.

A study's run folders stay out of git (dumps, restarts: gigabytes), so a lost disk loses every
reference the study measured against: on 2026-12-24 the map's two finished points (about two
core-hours of references) were gone and had to be run again. An archive keeps what the study's
tables are computed from -- the scene, the run's own record and CPU, the stability report and
the analysis summaries (ring profile, per revolution, zones, regime, angle of repose, the
analysis options) -- about 50 kB per run, in folders laid out like run folders, so that
``bench/compare_profiles.py``, ``bench/variants_vs_reference.py`` and ``bench/fidelity_map.py``
read an archived run as they read the run itself.

Usage::

    python bench/archive.py RUN [RUN ...] --to docs/fidelity-map/archive

Only analysed runs are archived (exit 2 names the first that is not); an archive already there
is replaced file by file. Paths of the machine that ran it (the run folder, its working
directory) are written as ``RUNS/<folder name>``: an archive in git names no path of one machine;
system paths (``/usr/...``: the engine) are kept.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

#: What an archived run keeps, relative to the run folder; the first four are required.
REQUIRED = ("scene.toml", "analysis/ring_profile.csv", "analysis/zones.json", "analysis/regime.json")
OPTIONAL = ("status.json", "stability.json", "analysis/ring_per_revolution.csv", "analysis/repose.json",
            "analysis/options.json")


def is_archivable(folder: Path) -> bool:
    """Whether ``folder`` is an analysed run (or an archive of one)."""
    return all((folder / name).is_file() for name in REQUIRED)


#: A quoted absolute path outside the system's own folders (JSON and TOML strings).
_LOCAL_PATH = re.compile(r'"/(?!usr/|bin/|etc/)[^"\n]*"')


def machine_neutral(text: str, run_name: str) -> str:
    """``text`` with every quoted absolute path of this machine written ``"RUNS/<run_name>"``."""
    return _LOCAL_PATH.sub(f'"RUNS/{run_name}"', text)


def archive_run(folder: Path, to: Path, extra: dict[str, str] | None = None) -> Path:
    """Copy the results of the analysed run ``folder`` to ``to / folder.name``.

    Parameters
    ----------
    folder : Path
        An analysed run folder.
    to : Path
        The archive: one sub-folder per run.
    extra : dict of str to str, optional
        Further files to write into the archived run, name to text (the study's CPU ledger
        entry of the run, say).

    Returns
    -------
    Path
        The archived run's folder.
    """
    if not is_archivable(folder):
        missing = [n for n in REQUIRED if not (folder / n).is_file()]
        raise FileNotFoundError(f"{folder}: not an analysed run (missing {', '.join(missing)})")
    dest = to / folder.name
    if dest.resolve() == folder.resolve():
        return dest
    for name in REQUIRED + OPTIONAL:
        src = folder / name
        if src.is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            (dest / name).write_text(machine_neutral(src.read_text(), folder.name))
    for name, text in (extra or {}).items():
        (dest / name).write_text(text)
    return dest


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+", help="analysed run folders")
    parser.add_argument("--to", type=Path, required=True, help="the archive folder")
    args = parser.parse_args(argv)
    for run in args.runs:
        if not is_archivable(run):
            print(f"{run}: not an analysed run folder", file=sys.stderr)
            sys.exit(2)
    for run in args.runs:
        print(archive_run(run, args.to))


if __name__ == "__main__":
    main()
