"""Does a full drum's ring profile depend on the distance from its end plates? Ring speed and
bead count per angle bin over the whole length, in the central slab and next to the plates.

Run as ``python bench/axial_slices.py FULL_RUN [SLAB_RUN] [--slab 0.04]``: ``FULL_RUN`` is an
analysed run with end plates, ``SLAB_RUN`` (optional) a periodic slab of the same scene to set
beside it. Reads the ring dumps after the first revolution (the transient) and prints one row
per 18-degree bin: the mean speed (m/s) and the beads in the ring per ``--slab`` metres of drum
length, for the whole length, the central slab, the slabs next to each plate (``--slab / 2``
each) and the periodic run. Angles: ``atan2(y, x)`` of the bead's centre, in the run's frame
(docs/conventions.md).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from drumlig.dump import read_frames  # noqa: E402
from drumlig.render.record import RunRecord  # noqa: E402

BINS = 20


def ring_profile(run: Path, keep) -> tuple[np.ndarray, np.ndarray]:
    """Mean speed (m/s) and mean beads per frame of each angle bin, shape (BINS,) each, of the
    ring beads whose ``keep(z, drum_length)`` is true."""
    record = RunRecord.load(run)
    d, length = record.derived, record.inputs["geometry"]["drum_length"]
    files = sorted((run / "dumps").glob("ring_*.bin"), key=lambda p: int(p.stem.split("_")[1]))
    files = [f for f in files if int(f.stem.split("_")[1]) >= d.steps_per_revolution]
    speed, count, frames = np.zeros(BINS), np.zeros(BINS), 0
    for frame in read_frames(files, columns=record.output["dump_columns"]):
        rho = np.hypot(frame["x"], frame["y"])
        mask = (rho > d.ring_inner) & (rho < d.ring_outer) & keep(frame["z"], length)
        theta = np.degrees(np.arctan2(frame["y"][mask], frame["x"][mask])) % 360
        index = (theta // (360 / BINS)).astype(int)
        v = np.sqrt(frame["vx"][mask] ** 2 + frame["vy"][mask] ** 2 + frame["vz"][mask] ** 2)
        speed += np.bincount(index, v, BINS)
        count += np.bincount(index, minlength=BINS)
        frames += 1
    return speed / np.maximum(count, 1), count / max(frames, 1)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("full", type=Path, help="analysed run with end plates")
    parser.add_argument("slab", type=Path, nargs="?", help="analysed periodic slab of the same scene")
    parser.add_argument("--slab-length", type=float, default=0.04, help="slab length compared, m (default 0.04)")
    args = parser.parse_args(argv)
    w = args.slab_length
    length = RunRecord.load(args.full).inputs["geometry"]["drum_length"]
    columns = {
        "whole": (lambda z, L: np.ones_like(z, bool), length / w),
        "central": (lambda z, L: np.abs(z - 0.5 * L) < 0.5 * w, 1.0),
        "at plates": (lambda z, L: (z < 0.5 * w) | (z > L - 0.5 * w), 1.0),
    }
    results = {name: ring_profile(args.full, keep) + (per,) for name, (keep, per) in columns.items()}
    if args.slab:
        slab_length = RunRecord.load(args.slab).inputs["geometry"]["drum_length"]
        results["slab run"] = ring_profile(args.slab, lambda z, L: np.ones_like(z, bool)) + (slab_length / w,)
    names = list(results)
    print("theta | speed m/s: " + "  ".join(f"{n:>9}" for n in names)
          + f" | beads per {w:g} m: " + "  ".join(f"{n:>9}" for n in names))
    for i in range(BINS):
        speeds = "  ".join(f"{results[n][0][i]:9.3f}" for n in names)
        beads = "  ".join(f"{results[n][1][i] / results[n][2]:9.2f}" for n in names)
        print(f"{i * 360 // BINS:5d} | {'':11}{speeds} | {'':14}{beads}")


if __name__ == "__main__":
    main()
