"""Compare the ring profiles, zones and regime calls of analysed runs against a reference run.

Each run folder must already be analysed (``drumlig analyse``): it holds
``analysis/ring_profile.csv`` (one row per angular bin: ``bin, theta_mid, speed_scaled,
speed_scaled_std, packing, packing_std, count, n_revolutions, ...``), ``analysis/zones.json`` and
``analysis/regime.json``. Nothing is recomputed; the files are only read.

For every run (the reference first, as a check: its errors are 0) one row is printed with

* ``speed_err`` -- relative L2 error of ``speed_scaled`` against the reference,
  ``||run - ref||_2 / ||ref||_2`` over the bins where both values are finite
  (``speed_bins`` of them; a bin without particles has a NaN speed);
* ``speed_ref_spread`` -- the reference's revolution-to-revolution spread expressed the same way,
  ``sqrt(sum_k std_ref,k^2) / ||ref||_2`` over the same bins, where ``std_ref,k`` is the
  reference's ``speed_scaled_std`` (the spread of bin k between its revolutions). An error near
  or below this level is within the reference's own noise; ``speed_err_over_spread`` is the ratio;
* ``speed_run_spread`` -- the same spread measure of the run itself (its own ``speed_scaled_std``,
  still divided by ``||ref||_2``);
* the same three for ``packing`` (``packing_std``);
* the zone I and zone II peak speeds and angles and the zone III extent (from ``zones.json``),
  the regime, the rule that fired and the under share (from ``regime.json``), plus ``beta``,
  ``drum_length`` and ``n_particles`` (the fill estimate) from the run's ``scene.toml`` and
  ``n_atoms`` (the beads actually rotating, after the trim) from its ``stability.json``, when
  the run has them.

Usage::

    python bench/compare_profiles.py REFERENCE RUN [RUN ...] [--csv OUT.csv]

``RUN`` may also be a folder of run folders: every analysed run folder directly inside it is
used. Exit status 2 when a folder is not an analysed run.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd

PROFILE = Path("analysis") / "ring_profile.csv"
ZONES = Path("analysis") / "zones.json"
REGIME = Path("analysis") / "regime.json"

#: Output columns, in order.
COLUMNS = [
    "run", "role", "beta", "drum_length", "n_particles", "n_atoms", "n_revolutions",
    "regime", "rule", "under_share", "depleted_top_back_deg",
    "zone1_peak", "zone1_angle", "zone2_peak", "zone2_angle",
    "zone3_extent", "zone3_start", "zone3_end",
    "speed_err", "speed_ref_spread", "speed_err_over_spread", "speed_run_spread", "speed_bins",
    "packing_err", "packing_ref_spread", "packing_err_over_spread", "packing_run_spread", "packing_bins",
]


class NotAnalysed(Exception):
    pass


def is_analysed(folder: Path) -> bool:
    return all((folder / p).is_file() for p in (PROFILE, ZONES, REGIME))


def load(folder: Path) -> dict:
    """The profile (indexed by bin), zones, regime and scene facts of one analysed run folder."""
    if not is_analysed(folder):
        missing = [str(p) for p in (PROFILE, ZONES, REGIME) if not (folder / p).is_file()]
        raise NotAnalysed(f"{folder}: not an analysed run folder (missing {', '.join(missing)})")
    profile = pd.read_csv(folder / PROFILE).set_index("bin").sort_index()
    zones = json.loads((folder / ZONES).read_text())
    regime = json.loads((folder / REGIME).read_text())
    scene: dict = {}
    if (folder / "scene.toml").is_file():
        with open(folder / "scene.toml", "rb") as fh:
            scene = tomllib.load(fh)
    stability: dict = {}
    if (folder / "stability.json").is_file():
        stability = json.loads((folder / "stability.json").read_text())
    return {"path": folder, "profile": profile, "zones": zones, "regime": regime, "scene": scene,
            "stability": stability}


def rel_l2(run: pd.DataFrame, ref: pd.DataFrame, column: str, min_count: float = 0.0) -> dict[str, float]:
    """Relative L2 error of ``column`` and the spreads, over the bins finite in both where the
    reference holds at least ``min_count`` particles per frame on average (a bin visited by a
    bead now and then has a mean speed that is noise)."""
    std = f"{column}_std"
    if len(run.index) != len(ref.index) or not (run.index == ref.index).all():
        raise ValueError(f"bins differ: run has {len(run)} bins, reference {len(ref)}")
    if not np.allclose(run["theta_mid"], ref["theta_mid"]):
        raise ValueError("bin centres differ between run and reference")
    a = run[column].to_numpy(float)
    b = ref[column].to_numpy(float)
    ok = np.isfinite(a) & np.isfinite(b)
    if min_count > 0 and "count" in ref:
        ok &= ref["count"].to_numpy(float) >= min_count
    n = int(ok.sum())
    if n == 0:
        return {"err": math.nan, "ref_spread": math.nan, "run_spread": math.nan, "bins": 0}
    norm = float(np.linalg.norm(b[ok]))
    sa = run[std].to_numpy(float)[ok] if std in run else np.full(n, np.nan)
    sb = ref[std].to_numpy(float)[ok] if std in ref else np.full(n, np.nan)
    # A bin can have a finite mean and a NaN std (one revolution only): count it as 0 spread.
    sa = np.nan_to_num(sa, nan=0.0)
    sb = np.nan_to_num(sb, nan=0.0)
    if norm == 0:
        return {"err": math.nan, "ref_spread": math.nan, "run_spread": math.nan, "bins": n}
    return {
        "err": float(np.linalg.norm(a[ok] - b[ok])) / norm,
        "ref_spread": float(np.sqrt(np.sum(sb ** 2))) / norm,
        "run_spread": float(np.sqrt(np.sum(sa ** 2))) / norm,
        "bins": n,
    }


def _get(d: dict, *keys, default=math.nan):
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return default
        d = d[k]
    return d


def _num(x) -> float:
    try:
        return float(x) if x is not None else math.nan
    except (TypeError, ValueError):
        return math.nan


def row(run: dict, ref: dict, role: str, min_count: float = 0.0) -> dict:
    p, q = run["profile"], ref["profile"]
    sp = rel_l2(p, q, "speed_scaled", min_count)
    pk = rel_l2(p, q, "packing", min_count)
    z, r, s = run["zones"], run["regime"], run["scene"]
    nrev = p["n_revolutions"].iloc[0] if "n_revolutions" in p else math.nan

    def ratio(e, spread):
        return e / spread if spread and math.isfinite(spread) and spread > 0 else math.nan

    return {
        "run": run["path"].name,
        "role": role,
        "beta": _num(_get(s, "inputs", "fill", "beta")),
        "drum_length": _num(_get(s, "inputs", "geometry", "drum_length")),
        "n_particles": _get(s, "derived", "n_particles", default=""),
        "n_atoms": _get(run["stability"], "atoms", "at_rotation_start", default=""),
        "n_revolutions": int(nrev) if math.isfinite(_num(nrev)) else "",
        "regime": r.get("regime", ""),
        "rule": r.get("rule", ""),
        "under_share": _num(_get(r, "evidence", "under_share")),
        "depleted_top_back_deg": _num(_get(r, "evidence", "depleted_top_back_deg")),
        "zone1_peak": _num(z.get("zone1_peak")),
        "zone1_angle": _num(z.get("zone1_angle")),
        "zone2_peak": _num(z.get("zone2_peak")),
        "zone2_angle": _num(z.get("zone2_angle")),
        "zone3_extent": _num(z.get("zone3_extent")),
        "zone3_start": _num(z.get("zone3_start")),
        "zone3_end": _num(z.get("zone3_end")),
        "speed_err": sp["err"],
        "speed_ref_spread": sp["ref_spread"],
        "speed_err_over_spread": ratio(sp["err"], sp["ref_spread"]),
        "speed_run_spread": sp["run_spread"],
        "speed_bins": sp["bins"],
        "packing_err": pk["err"],
        "packing_ref_spread": pk["ref_spread"],
        "packing_err_over_spread": ratio(pk["err"], pk["ref_spread"]),
        "packing_run_spread": pk["run_spread"],
        "packing_bins": pk["bins"],
    }


def expand(paths: list[Path]) -> list[Path]:
    """Run folders as given; a folder of runs becomes its analysed run folders (sorted by name)."""
    out: list[Path] = []
    for p in paths:
        if is_analysed(p):
            out.append(p)
            continue
        kids = sorted(k for k in p.iterdir() if k.is_dir() and is_analysed(k)) if p.is_dir() else []
        out.extend(kids if kids else [p])  # a non-run is kept so that load() reports it
    return out


def fmt(v, col: str) -> str:
    if isinstance(v, float):
        if math.isnan(v):
            return "-"
        if col.endswith(("_angle", "_extent", "_start", "_end", "_deg")):
            return f"{v:.0f}"
        if col in ("beta", "drum_length"):
            return f"{v:g}"
        return f"{v:.3f}"
    return str(v)


PRINTED = [
    ("run", "run"), ("beta", "beta"), ("drum_length", "P m"), ("n_atoms", "N"),
    ("regime", "reg"), ("under_share", "s"),
    ("speed_err", "speed err"), ("speed_ref_spread", "ref spread"), ("speed_bins", "bins"),
    ("packing_err", "pack err"), ("packing_ref_spread", "ref spread"), ("packing_bins", "bins"),
    ("zone1_peak", "zI peak"), ("zone1_angle", "zI deg"),
    ("zone2_peak", "zII peak"), ("zone2_angle", "zII deg"),
    ("zone3_extent", "zIII deg"),
]


def print_table(rows: list[dict], out=sys.stdout) -> None:
    cells = [[h for _, h in PRINTED]] + [[fmt(r[c], c) for c, _ in PRINTED] for r in rows]
    widths = [max(len(line[i]) for line in cells) for i in range(len(PRINTED))]
    for j, line in enumerate(cells):
        print("  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(line, widths))), file=out)
        if j == 0:
            print("  ".join("-" * w for w in widths), file=out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("reference", type=Path, help="analysed reference run folder")
    ap.add_argument("runs", type=Path, nargs="+", help="analysed run folders (or folders of runs)")
    ap.add_argument("--csv", type=Path, help="also write the full table (all columns) as CSV here")
    args = ap.parse_args(argv)
    try:
        ref = load(args.reference)
        runs = [load(p) for p in expand(args.runs)]
    except NotAnalysed as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    rows = [row(ref, ref, "reference")] + [row(r, ref, "run") for r in runs]
    print(f"reference: {args.reference}")
    print("err: ||run - ref||_2 / ||ref||_2 over the bins finite in both; "
          "ref spread: sqrt(sum std_ref^2) / ||ref||_2 over the same bins")
    print_table(rows)
    if args.csv:
        args.csv.parent.mkdir(parents=True, exist_ok=True)
        with open(args.csv, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=COLUMNS)
            w.writeheader()
            for r in rows:
                w.writerow({k: (f"{v:.6g}" if isinstance(v, float) and not math.isnan(v) else ("" if isinstance(v, float) else v))
                            for k, v in r.items()})
        print(f"csv: {args.csv}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
