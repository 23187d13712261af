"""Throughput of drumlig's dump readers against a per-line pure-Python parser.

Run as ``python bench/bench_readers.py``.  Writes, in a temporary folder, one
binary and one text dump of the same 4 frames x 50,000 atoms (200,000 rows x 9
columns: id type x y z vx vy vz radius, drum-like values, binary in 2 chunks per
frame as from 2 MPI ranks, text in LIGGGHTS' default %g format), then times
each reader over the whole file, best of 3 runs, and prints a table.

Targets: binary >= 20 M rows/s; text >= 4x the per-line parser.
"""

from __future__ import annotations

import struct
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from drumlig.dump import read_frames  # noqa: E402

NAMES = ("id", "type", "x", "y", "z", "vx", "vy", "vz", "radius")
FRAMES, ATOMS, REPEATS = 4, 50_000, 3
BOX = np.array([[-0.21, 0.21], [-0.21, 0.21], [0.0, 0.16]])


def make_rows(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 9) rows of a drum of radius 0.2 m and length 0.16 m."""
    rho = 0.2 * np.sqrt(rng.uniform(0.0, 1.0, n))
    phi = rng.uniform(0.0, 2 * np.pi, n)
    return np.column_stack([
        rng.permutation(n) + 1, np.ones(n),
        rho * np.cos(phi), rho * np.sin(phi), rng.uniform(0.0, 0.16, n),
        rng.normal(0.0, 0.3, (n, 3)), rng.uniform(0.0036, 0.0044, n),
    ])


def binary_frame(ts: int, rows: np.ndarray) -> bytes:
    """This LIGGGHTS build's binary frame, split in two chunks (two ranks)."""
    n, ncols = rows.shape
    half = n // 2
    parts = [struct.pack("<qqi6i", ts, n, 0, *[3] * 6), BOX.tobytes(), struct.pack("<ii", ncols, 2)]
    for chunk in (rows[:half], rows[half:]):
        parts += [struct.pack("<i", chunk.size), np.ascontiguousarray(chunk, "<f8").tobytes()]
    return b"".join(parts)


def text_frame(ts: int, rows: np.ndarray) -> bytes:
    """A text frame as LIGGGHTS writes it by default: %d ids, %g reals, trailing space."""
    head = (f"ITEM: TIMESTEP\n{ts}\nITEM: NUMBER OF ATOMS\n{len(rows)}\n"
            "ITEM: BOX BOUNDS mm mm mm\n" + "".join(f"{lo:g} {hi:g}\n" for lo, hi in BOX)
            + "ITEM: ATOMS " + " ".join(NAMES) + " \n")
    fmt = "%d %d " + "%g " * 7 + "\n"
    return head.encode() + "".join(fmt % tuple(r) for r in rows).encode()


def read_per_line(path: Path) -> list[tuple[int, np.ndarray]]:
    """Pizza.py/LPP style: read a line, split it, float each field."""
    frames = []
    with open(path) as fh:
        while fh.readline():  # ITEM: TIMESTEP
            ts = int(fh.readline())
            fh.readline()
            n = int(fh.readline())
            fh.readline()
            box = [[float(w) for w in fh.readline().split()] for _ in range(3)]  # noqa: F841
            ncols = len(fh.readline().split()) - 2
            atoms = np.zeros((n, ncols))
            for i in range(n):
                atoms[i] = [float(w) for w in fh.readline().split()]
            frames.append((ts, atoms))
    return frames


def read_drumlig(path: Path, columns=None) -> list[tuple[int, np.ndarray]]:
    return [(f.timestep, f["x"]) for f in read_frames(path, columns=columns)]


def best_time(func, *args) -> tuple[float, object]:
    best, result = float("inf"), None
    for _ in range(REPEATS):
        start = time.perf_counter()
        result = func(*args)
        best = min(best, time.perf_counter() - start)
    return best, result


def main() -> None:
    rng = np.random.default_rng(20240611)
    frames = [(1000 * (k + 1), make_rows(rng, ATOMS)) for k in range(FRAMES)]
    rows = FRAMES * ATOMS
    with tempfile.TemporaryDirectory() as tmp:
        binp, txtp = Path(tmp) / "bench.bin", Path(tmp) / "bench.txt"
        binp.write_bytes(b"".join(binary_frame(ts, r) for ts, r in frames))
        txtp.write_bytes(b"".join(text_frame(ts, r) for ts, r in frames))
        t_bin, got_bin = best_time(read_drumlig, binp, NAMES)
        t_txt, got_txt = best_time(read_drumlig, txtp)
        t_line, got_line = best_time(read_per_line, txtp)
        sizes = binp.stat().st_size, txtp.stat().st_size
    # The readers must agree, or the timings mean nothing.
    for (ts_b, x_b), (ts_t, x_t), (ts_l, a_l) in zip(got_bin, got_txt, got_line):
        assert ts_b == ts_t == ts_l
        np.testing.assert_allclose(x_t, x_b, rtol=5e-6)
        np.testing.assert_array_equal(x_t, a_l[:, 2])
    report(rows, sizes, t_bin, t_txt, t_line)


def report(rows, sizes, t_bin, t_txt, t_line) -> None:
    print(f"{FRAMES} frames x {ATOMS:,} atoms = {rows:,} rows x {len(NAMES)} columns; "
          f"binary {sizes[0] / 1e6:.1f} MB, text {sizes[1] / 1e6:.1f} MB; best of {REPEATS}")
    print(f"{'reader':<34}{'best s':>9}{'M rows/s':>10}{'MB/s':>8}")
    for name, t, size in [("drumlig binary (.bin)", t_bin, sizes[0]),
                          ("drumlig text (pandas C engine)", t_txt, sizes[1]),
                          ("per-line Python (Pizza.py style)", t_line, sizes[1])]:
        print(f"{name:<34}{t:>9.4f}{rows / t / 1e6:>10.2f}{size / t / 1e6:>8.0f}")
    ratio = t_line / t_txt
    print(f"text / per-line speed-up: {ratio:.1f}x (target >= 4x: {'met' if ratio >= 4 else 'MISSED'})")
    print(f"binary: {rows / t_bin / 1e6:.1f} M rows/s "
          f"(target >= 20 M rows/s: {'met' if rows / t_bin >= 20e6 else 'MISSED'})")


if __name__ == "__main__":
    main()
