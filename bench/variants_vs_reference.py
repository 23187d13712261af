"""Variants of a preset against the reference of their point, by the fidelity map's criterion.

Run as ``python bench/variants_vs_reference.py REFERENCE RUN [RUN ...] [--csv OUT.csv]``. Every
folder must be analysed (``drumlig analyse``). One row per run: the free surface's dynamic angle
of repose (``analysis/repose.json``), the speed and packing errors against the reference (relative
L2 over the bins the reference fills with at least ``MIN_COUNT`` beads per frame, as
``bench/fidelity_map.py`` computes them), the regime call and its under share, the zone-I and
zone-II peaks, zone III's extent and the engine CPU over all sessions (``status.json``). The
tables of ``docs/fidelity-map/rolling_friction.csv`` and ``draft_variants_*.csv`` are of this kind.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import compare_profiles as cp  # bench/compare_profiles.py, beside this script
from fidelity_map import MIN_COUNT, engine_cpu


def row(run: Path, reference_profile) -> dict:
    data = cp.load(run)
    speed = cp.rel_l2(data["profile"], reference_profile, "speed_scaled", MIN_COUNT)
    packing = cp.rel_l2(data["profile"], reference_profile, "packing", MIN_COUNT)
    analysis = run / "analysis"
    repose = json.loads((analysis / "repose.json").read_text())
    regime = json.loads((analysis / "regime.json").read_text())
    zones = json.loads((analysis / "zones.json").read_text())
    return {"run": run.name, "angle_of_repose_deg": round(repose["angle"], 2),
            "speed_err": round(speed["err"], 4), "packing_err": round(packing["err"], 4),
            "regime": regime.get("regime"), "under_share": round((regime.get("evidence") or {}).get("under_share", float("nan")), 3),
            "zone1_peak": zones.get("zone1_peak"), "zone2_peak": zones.get("zone2_peak"),
            "zone3_extent": zones.get("zone3_extent"), "engine_cpu_s": round(engine_cpu(run), 1)}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("reference", type=Path, help="the point's analysed reference run")
    parser.add_argument("runs", type=Path, nargs="+", help="analysed variant runs of the same scene")
    parser.add_argument("--csv", type=Path, help="also write the rows here")
    args = parser.parse_args(argv)
    reference = cp.load(args.reference)["profile"]
    rows = [row(run, reference) for run in [args.reference, *args.runs]]
    names = list(rows[0])
    print("  ".join(names))
    for r in rows:
        print("  ".join(str(r[n]) for n in names))
    if args.csv:
        with open(args.csv, "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=names)
            writer.writeheader()
            writer.writerows(rows)
        print(f"wrote {args.csv}", file=sys.stderr)


if __name__ == "__main__":
    main()
