"""How much did reading the free surface through the drum's wall bias the angle and the reach?

Before 2026-12-25 the repose fit kept the columns where the bed rests against the wall (a drum
filled far above its axis, on the lifted side). Since then it leaves them out
(``AnalysisOptions.repose_wall_clearance``) and keeps their heights in ``repose.json``
(``x_wall``, ``y_wall``), so the old fit, a line through every column, can be redone from the
file. Run as ``python bench/repose_wall.py RUN [RUN ...] [--csv FILE]``: each ``RUN`` is an
analysed run folder. One row per run: the columns left out, the angle, the surface's height
above the axis h, and the flowing layer's reach (``drumlig.analyse.layer``) with the wall columns
(old) and without (new), and the call, which does not depend on the fit.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from drumlig.analyse.layer import layer_of_map  # noqa: E402


def through_the_wall(repose: dict) -> dict:
    """``repose`` refitted through every column, the wall's included: the fit before 2026-12-25."""
    x = np.r_[np.asarray(repose["x"], float), np.asarray(repose.get("x_wall", []), float)]
    y = np.r_[np.asarray(repose["y_surface"], float), np.asarray(repose.get("y_wall", []), float)]
    slope, intercept = np.polyfit(x, y, 1)
    return {**repose, "slope": float(slope), "intercept": float(intercept),
            "angle": math.degrees(math.atan(slope)), "x": x, "y_surface": y}


def compare(run: Path) -> dict | None:
    """One row for an analysed run folder; None when it has no fit or no wall record."""
    folder = run / "analysis"
    try:
        repose = json.loads((folder / "repose.json").read_text())
        scene = tomllib.loads((run / "scene.toml").read_text())
        regime = json.loads((folder / "regime.json").read_text())
        section = pd.read_csv(folder / "section.csv")
    except (OSError, ValueError):
        return None
    if repose.get("angle") is None or "x_wall" not in repose:
        return None
    geometry = scene["inputs"]["geometry"]
    rd, omega = float(geometry["drum_radius"]), float(scene["derived"]["omega"])
    rp = rd / float(geometry["ratio"])
    old = through_the_wall(repose)
    row = {"run": run.name, "regime": regime.get("regime"), "wall_columns": len(repose["x_wall"]),
           "columns": len(repose["x"])}
    for label, fit in (("old", old), ("new", repose)):
        layer = layer_of_map(section, fit, rd, rp, omega)
        row[f"angle_{label}"] = fit["angle"]
        row[f"h_{label}_mm"] = 1e3 * layer.surface_height if layer is not None else math.nan
        row[f"reach_{label}"] = layer.reach if layer is not None else math.nan
    return row


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--csv", type=Path, help="also write the table here")
    a = ap.parse_args(argv)
    rows = [r for r in (compare(run) for run in a.runs) if r is not None]
    if not rows:
        print("no analysed run with a wall record (analyse it with drumlig >= the wall clearance)")
        return 1
    table = pd.DataFrame(rows).sort_values("run")
    print(table.to_string(index=False, float_format=lambda v: f"{v:.2f}"))
    hit = table[table["wall_columns"] > 0]
    print(f"\n{len(hit)} of {len(table)} run(s) have columns against the wall"
          + (f"; angle shift {(hit['angle_new'] - hit['angle_old']).min():+.1f} to "
             f"{(hit['angle_new'] - hit['angle_old']).max():+.1f} deg, reach shift "
             f"{(hit['reach_new'] - hit['reach_old']).min():+.2f} to {(hit['reach_new'] - hit['reach_old']).max():+.2f}"
             if len(hit) else ""))
    if a.csv:
        table.to_csv(a.csv, index=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
