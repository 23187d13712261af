"""What the small scene's two cheap choices cost and change: wall facets and the pour's overfill.

Run as ``python bench/small_scene.py [--seeds 10007 20011] [--betas 0.5 1.5] [--out DIR]``.
For each fill height and seed it renders the small scene (Rd 5 cm, a few hundred beads, one
revolution) four ways -- 48 or 24 facets around each circle (``numerics.min_segments``, with
``mesh_size`` 0.008 or 0.016 m) and a pour that stops 2 or 1 diameters above h0
(``fill.overfill``) -- runs each with one engine process, one after the other, and prints a
table: pours, beads at rotation start, the settled surface against h0 (in diameters), the
mean speed of the turning bed, and the CPU time of the fill and of the rotation, each as a
ratio to the first variant of the same seed (the machine's noise cancels in ratios of one run).
"""

from __future__ import annotations

import argparse
import re
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from drumlig.dump import read_frames  # noqa: E402
from drumlig.engine import find_engine  # noqa: E402
from drumlig.render.folder import render_run  # noqa: E402
from drumlig.render.record import RunRecord  # noqa: E402
from drumlig.render.scene import small_scene  # noqa: E402
from drumlig.run.bed import surface_height  # noqa: E402
from engine_run import LOOP, run_deck  # noqa: E402  (bench/engine_run.py, beside this script)

_POUR = re.compile(r"drumlig: pour (\d+) of")

#: (label, numerics fields, fill fields): the old small scene first, the ratios' reference
VARIANTS = (
    ("48 facets, overfill 2", {"mesh_size": 0.008, "min_segments": 48}, {"overfill": 2.0}),
    ("48 facets, overfill 1", {"mesh_size": 0.008, "min_segments": 48}, {"overfill": 1.0}),
    ("24 facets, overfill 2", {"mesh_size": 0.016, "min_segments": 24}, {"overfill": 2.0}),
    ("24 facets, overfill 1", {"mesh_size": 0.016, "min_segments": 24}, {"overfill": 1.0}),
)


def run_once(run: Path, engine: str) -> dict[str, float]:
    """Run ``run/deck.lmp``: its CPU time split into fill and rotation by the loop times."""
    cpu, text = run_deck(run, engine)
    loops = LOOP.findall(text)
    seconds = [float(t) for t, _, _ in loops]
    share = seconds[-1] / sum(seconds)  # the last run of the deck is the rotation
    return {"cpu_fill": cpu * (1 - share), "cpu_rotation": cpu * share,
            "pours": len(_POUR.findall(text)), "atoms": int(loops[-1][2])}


def frames(run: Path, pattern: str) -> list:
    record = RunRecord.load(run)
    return list(read_frames(sorted(run.glob(pattern)), columns=record.output["dump_columns"]))


def bed_numbers(run: Path) -> dict[str, float]:
    """The settled surface's distance from h0 (diameters) and the turning bed's mean speed (m/s)."""
    record = RunRecord.load(run)
    d, g = record.derived, record.inputs["geometry"]
    bed = frames(run, "dumps/settled_*.bin")[0]
    surface = surface_height(bed["y"], bed["radius"], g["drum_radius"], d.pipe_radius, g["drum_length"])
    speeds = [np.mean(np.sqrt(f["vx"] ** 2 + f["vy"] ** 2 + f["vz"] ** 2)) for f in frames(run, "dumps/full_*.bin")[1:]]
    return {"surface_d": (surface - d.h0) / d.diameter_mean, "speed": float(np.mean(speeds))}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[10007, 20011])
    parser.add_argument("--betas", type=float, nargs="+", default=[0.5, 1.5])
    parser.add_argument("--out", type=Path, default=None, help="keep the runs here (default: a temporary folder)")
    args = parser.parse_args(argv)
    out = args.out or Path(tempfile.mkdtemp(prefix="small_scene_"))
    engine = find_engine()
    print(f"{'beta':>5} {'seed':>6}  {'variant':<22} {'pours':>5} {'beads':>5} {'surface-h0 (d)':>14} "
          f"{'speed m/s':>9} {'fill CPU':>8} {'ratio':>5} {'rot CPU':>7} {'ratio':>5}")
    for beta in args.betas:
        for seed in args.seeds:
            first = None
            for label, numerics, fill in VARIANTS:
                scene = small_scene().updated(numerics={**numerics, "seed": seed}, fill={**fill, "beta": beta})
                name = f"b{beta:g}_s{seed}_{label.replace(' ', '').replace(',', '_')}"
                shutil.rmtree(out / name, ignore_errors=True)
                run = render_run(scene, out, name=name, mesh_cache=out / "meshes")
                row = {**run_once(run, engine), **bed_numbers(run)}
                first = first or row
                print(f"{beta:5g} {seed:6d}  {label:<22} {row['pours']:5d} {row['atoms']:5d} {row['surface_d']:+14.2f} "
                      f"{row['speed']:9.4f} {row['cpu_fill']:8.1f} {row['cpu_fill'] / first['cpu_fill']:5.2f} "
                      f"{row['cpu_rotation']:7.1f} {row['cpu_rotation'] / first['cpu_rotation']:5.2f}", flush=True)
    if args.out is None:
        shutil.rmtree(out)


if __name__ == "__main__":
    main()
