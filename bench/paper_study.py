"""The paper's study, whole: the campaign's grid, its second stages, its figures and its claims table.

The campaign is the grid of the paper (section 2 and Appendix A): 4 drum speeds (10, 20, 30, 40
rpm, Fr 0.0224 .. 0.358) x 4 pipes (C0 .. C3, Rd/Rp 10/3, 5, 10, 15) x beta -1 .. 2 in steps of
0.5, then beta 3 and 4 for the (pipe, speed) columns where Monoflow-up has not appeared by
beta 2. It runs with drumlig's own commands (``drumlig sweep --grid``, ``drumlig run``,
``drumlig analyse``); this script plans it, computes its later stages from what has finished,
collects the finished runs into a small committed table, and turns that table into the
paper's figures and a table of the paper's claims with computed verdicts. See
``docs/paper-study.md``.

Subcommands::

    plan [--write GRID]                   the grid (112 points), the commands; --write the grid file
    pending [SRC] [--first N] [--write GRID]
                                          the stage-1 points SRC has no call for, most wanted first
    extend SUMMARY [--write GRID]         stage 2: beta 3, 4 where MU has not appeared by beta 2
    bracket SUMMARY [--write GRID]        one step outward where a column's end regime is not reached
    rerun-uncertain SUMMARY [--write GRID] [--fidelity NAME]
                                          the points whose regime call is uncertain, at a second seed
    collect RUNS --out DIR                summary.csv + profiles.csv of the finished runs (to commit)
    progress SRC [--out FILE.md]          what is done and pending (stages 1-3, bracketing), and the CPU so far
    figures SRC --out DIR                 every figure; or one: fig3 fig4 fig5 fig6 fig7 fig8 fig9 fig10
    claims SRC --out docs/paper-comparison.md
    layers SUMMARY [--causes SUMMARY] [--out FILE.md]
                                          the flowing layer's depth against the pipe's bottom, per run
    causes plan [--write GRID]            the cause runs (ends, friction rule, wall friction, length, Fr, rolling)
    causes shift CAUSE_SRC --baseline SRC [--out FILE.md]
                                          boundary shift per cause

``SRC`` is a folder of runs (after ``drumlig analyse RUNS``: its ``summary.csv``, and each run's
``scene.toml``, ``status.json`` and ``analysis/ring_profile.csv``), a collected ``summary.csv``
(with ``profiles.csv`` beside it), or any summary table of ``drumlig analyse``. A summary alone
holds no per-bin profiles: the profile figures then say so and are not drawn. ``--regimes CSV``
lays recomputed calls (``bench/recompute_regimes.py --csv``) over a summary written by an older
rule. Only files are read; every file is written atomically; missing points are listed, never
fatal.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np
import pandas as pd

from drumlig.analyse.layer import BASE_FRACTION, OFFSETS as LAYER_OFFSETS, LayerOptions, layer_of_map
from drumlig.analyse.regime import RegimeOptions, classify
from drumlig.analyse.regions import CORE_SPEED_FRACTION, bed_regions
from drumlig.analyse.surface import outline_gap, outline_of_map, shape_of_repose
from drumlig.errors import DrumligError
from drumlig.files import write_atomic, write_csv_atomic
from drumlig.render.fidelity import FIDELITIES, get_fidelity
from drumlig.render.geometry import bed_area
from drumlig.render.scene import Fill
from drumlig.run.cost import unrecorded_cpu

# ----------------------------------------------------------------------------------- the plan

#: The fidelity preset of the campaign: ``fast``, the one preset the fidelity map
#: (docs/fidelity.md) found within the bounds at all nine of its points (worst 1.8 % speed,
#: 2.8 % packing, within the reference's noise at eight), at 1.3-3.2x less CPU. The draft is
#: 7-10x cheaper but misses the bounds (up to 19 % speed, 46 % packing) and moves the
#: Biflow/Monoflow-down boundary. The preset is a ``drumlig sweep --fidelity``
#: option, not part of the grid file.
PRESET = "fast"

RPMS = (10.0, 20.0, 30.0, 40.0)
CONFIGS = {"C0": 10 / 3, "C1": 5.0, "C2": 10.0, "C3": 15.0}  # as drumlig.render.choices.CONFIGS
BETAS = (-1.0, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0)
EXTENSION_BETAS = (3.0, 4.0)
SECOND_SEED = 20011  # the second seed root of docs/regime.md
DRUM_RADIUS = 0.2
G = 9.81

HERE = Path(__file__).resolve().parent
GRID_FILE = HERE / "paper_study_grid.toml"
CAUSES_FILE = HERE / "paper_study_causes.toml"
RUNS = "runs/"

REGIMES = ("MD", "BF", "MU")
RANK = {"MD": 0, "BF": 1, "MU": 2}
BIN_WIDTH = 18.0
#: The error of a zone width read from 18-degree bins: a uniform quantisation (18 / sqrt(12)).
WIDTH_ERR = BIN_WIDTH / math.sqrt(12.0)
#: A trend counts when its slope exceeds this many standard errors (its error bar).
SIGMAS = 2.0


def froude(rpm: float, rd: float = DRUM_RADIUS) -> float:
    omega = rpm * 2 * math.pi / 60
    return rd * omega**2 / G


def _tag(x: float) -> str:
    return f"{x:g}"


def _point_table(config: str, rpm: float, beta: float, extra: dict | None = None) -> dict[str, Any]:
    t: dict[str, Any] = {"geometry": {"config": config}, "motion": {"rpm": float(rpm)}, "fill": {"beta": float(beta)}}
    for section, values in (extra or {}).items():
        t.setdefault(section, {}).update(values)
    return t


def fits(config: str, beta: float) -> bool:
    """The bed surface stays inside the drum: |beta Rp| < Rd (docs/conventions.md)."""
    return abs(beta) / CONFIGS[config] < 1.0 - 1e-9


def plan_points() -> list[dict[str, Any]]:
    """Stage 1: every (pipe, speed, beta) of the grid, as grid-file tables."""
    return [_point_table(c, rpm, b) for c in CONFIGS for rpm in RPMS for b in BETAS]


def _toml_value(v: Any) -> str:
    if isinstance(v, dict):  # a nested section, e.g. particles.material
        return _inline_table(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    return json.dumps(str(v))


def _inline_table(values: dict[str, Any]) -> str:
    return "{ " + ", ".join(f"{k} = {_toml_value(v)}" for k, v in values.items()) + " }"


def grid_toml(tables: Sequence[dict[str, Any]], header: str) -> str:
    """A ``drumlig sweep --grid`` file: one ``[[scene]]`` table per point."""
    lines = [f"# {line}" if line else "#" for line in header.strip().splitlines()] + [""]
    for t in tables:
        lines.append("[[scene]]")
        if "name" in t:
            lines.append(f"name = {_toml_value(t['name'])}")
        for section, values in t.items():
            if section == "name":
                continue
            lines.append(f"{section} = {_inline_table(values)}")
        lines.append("")
    return "\n".join(lines)


def _plan_header() -> str:
    return f"""The paper's study, stage 1: {len(RPMS)} speeds x {len(CONFIGS)} pipes x {len(BETAS)} fill heights
= {len(plan_points())} runs. Written by `python bench/paper_study.py plan --write` (do not edit by hand).
Render and run (resumable; the preset is a sweep option, PRESET in bench/paper_study.py):
  drumlig sweep --grid bench/paper_study_grid.toml --fidelity {PRESET} --out runs/
  drumlig run runs/ --jobs 2 --np 1
  drumlig analyse runs/
Preset '{PRESET}': the one the fidelity map validated (docs/fidelity.md).
After a lost disk, render only what the committed summary lacks:
  python bench/paper_study.py pending docs/paper-study/data/summary.csv --write runs/pending.toml
Stage 2 (beta 3, 4 where MU has not appeared by beta 2): python bench/paper_study.py extend runs/"""


def sweep_command(grid: str, out: str = RUNS, preset: str = PRESET) -> str:
    return f"drumlig sweep --grid {grid} --fidelity {preset} --out {out}"


# ----------------------------------------------------------------------------------- loading


@dataclass
class Study:
    """What the figures and claims read: one row per run, and the runs' ring profiles."""

    summary: pd.DataFrame
    profiles: pd.DataFrame | None
    source: str
    notes: list[str] = field(default_factory=list)
    #: The flowing layer's depth per run (:func:`layer_row`), joined with the run's call; None
    #: when the source has no such table.
    layers: pd.DataFrame | None = None

    @property
    def called(self) -> pd.DataFrame:
        return self.summary[self.summary["has_call"]]


#: The flowing-layer table `collect` writes beside a collected summary.csv (:func:`layer_row`).
LAYER_FILE = "flowing_layer.csv"
PROFILE_COLUMNS = ["bin", "theta_lo", "theta_hi", "theta_mid", "speed_scaled", "speed_scaled_std",
                   "packing", "packing_std", "v_theta", "v_theta_std", "count"]
_FIDELITY_KNOBS = (("geometry", "ends"), ("geometry", "drum_length"), ("numerics", "dt_fraction"),
                   ("numerics", "rolling_friction"), ("numerics", "stiffness_scale"), ("numerics", "mixing_rule"),
                   ("numerics", "revolutions"), ("output", "ring_dumps_per_revolution"))


def _bool(v: Any) -> Any:
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return None
    s = str(v).strip().lower()
    return True if s == "true" else False if s == "false" else None


def fidelity_label(inputs: dict[str, Any]) -> tuple[str, str]:
    """(label, knobs) of a run's ``scene.toml`` inputs: the nearest preset, plus what differs."""
    knobs = {f"{s}.{k}": inputs.get(s, {}).get(k) for s, k in _FIDELITY_KNOBS}
    try:
        from drumlig.render.fidelity import FIDELITIES, apply_fidelity
        from drumlig.render.scene import Scene
    except ImportError:  # pragma: no cover - drumlig is installed with this script
        return "unknown", json.dumps(knobs)
    radius = float(inputs.get("particles", {}).get("radius", 0.004))
    best = None
    for name in sorted(FIDELITIES, key=lambda n: n != "standard"):  # a tie goes to the defaults
        d = apply_fidelity(Scene(), name).to_dict()
        diff = {}
        for s, k in _FIDELITY_KNOBS:
            want, have = d[s][k], inputs.get(s, {}).get(k)
            if k == "drum_length" and have is not None:
                want, have = round(want / (2 * 0.004), 3), round(float(have) / (2 * radius), 3)  # in diameters
            if isinstance(want, float) and have is not None and not isinstance(have, str):
                same = math.isclose(float(have), want, rel_tol=1e-6, abs_tol=1e-12)
            else:
                same = want == have
            if not same:
                diff[k] = f"{have:g}d" if k == "drum_length" else have  # drum length in bead diameters
        if best is None or len(diff) < len(best[1]):
            best = (name, diff)
    name, diff = best
    label = name + "".join(f" +{k}={v:g}" if isinstance(v, float) else f" +{k}={v}" for k, v in diff.items())
    return label, ";".join(f"{k}={v}" for k, v in knobs.items())


def _cpu(status: dict[str, Any] | None) -> float:
    if not status:
        return math.nan
    sessions = [status] + list(status.get("history") or [])
    vals = [s.get("cpu_time_s") for s in sessions if s.get("cpu_time_s") is not None]
    return float(sum(vals)) if vals else math.nan


def _cpu_total(df: pd.DataFrame, column: str = "cpu_s") -> float:
    """The summed CPU column of a table (core-s; NaN where the table has no such column)."""
    if column not in df:
        return math.nan
    return float(np.nansum(pd.to_numeric(df[column], errors="coerce")))


def _unrecorded_total(df: pd.DataFrame) -> float:
    """The summed ``cpu_unrecorded_s`` of a table (0 where the column is missing: an older record)."""
    total = _cpu_total(df, "cpu_unrecorded_s")
    return 0.0 if math.isnan(total) else total


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def read_run_folder(run_dir: Path) -> tuple[dict[str, Any], pd.DataFrame | None]:
    """What a run folder's files say beyond the summary: seed, fidelity, CPU, state, the parsed
    ``scene``; its profile."""
    info: dict[str, Any] = {}
    try:
        scene = tomllib.loads((run_dir / "scene.toml").read_text())
        info["scene"] = scene
        inputs = scene.get("inputs", {})
        info["seed"] = inputs.get("numerics", {}).get("seed")
        info["fidelity"], info["fidelity_knobs"] = fidelity_label(inputs)
        info["trim"] = inputs.get("fill", {}).get("trim")
    except (OSError, tomllib.TOMLDecodeError):
        pass
    status = _read_json(run_dir / "status.json")
    info["state"] = status.get("state") if status else None
    info["cpu_s"] = _cpu(status)
    info["cpu_unrecorded_s"] = unrecorded_cpu(status)
    profile = None
    p = run_dir / "analysis" / "ring_profile.csv"
    if p.is_file():
        try:
            profile = pd.read_csv(p)
        except (OSError, ValueError, pd.errors.ParserError):
            profile = None
    return info, profile


LAYER_COLUMNS = ["run", "angle", "surface_height", "pipe_bottom_depth", "zero_depth", "zero_depth_min",
                 "zero_depth_max", "layer_depth", "layer_depth_min", "layer_depth_max", "reach", "normals",
                 "base_fraction", "zero_depth_near", "reach_near", "surface_rms_far", "surface_s_far",
                 "surface_bow_far", "surface_columns_far", "surface_step_far", "outline_angle", "outline_gap", "reach_outline",
                 "outline_rms_far", "outline_s_far", "outline_bow_far", "outline_columns_far", "outline_step_far",
                 "material_area", "slow_area", "slow_radius", "plug_area", "plug_radius", "slow_area_f15",
                 "plug_area_f15", "slow_area_f35", "plug_area_f35"]


def layer_row(run_dir: Path, scene: dict[str, Any] | None) -> dict[str, Any] | None:
    """The flowing layer of an analysed run folder against its pipe (``drumlig.analyse.layer``),
    from ``analysis/section.csv``, the surface fitted in ``analysis/repose.json`` and the run's
    parsed ``scene.toml`` (:func:`read_run_folder`'s ``scene``); None without them."""
    section, repose = run_dir / "analysis" / "section.csv", _read_json(run_dir / "analysis" / "repose.json")
    if scene is None or not section.is_file() or not repose:
        return None
    try:
        geometry = scene["inputs"]["geometry"]
        rd, ratio, omega = float(geometry["drum_radius"]), float(geometry["ratio"]), float(scene["derived"]["omega"])
        sec = pd.read_csv(section)
        layer = layer_of_map(sec, repose, rd, rd / ratio, omega)
        near = layer_of_map(sec, repose, rd, rd / ratio, omega, LayerOptions(offsets=near_offsets(ratio)))
    except (OSError, KeyError, ValueError, pd.errors.ParserError):  # ConfigError is a ValueError
        return None
    if layer is None or near is None:
        return None
    cell = _section_cell(run_dir)
    return {"run": run_dir.name, "angle": repose.get("angle"), **layer.as_dict(),
            "zero_depth_near": near.zero_depth, "reach_near": near.reach, **surface_far(sec, repose, rd),
            **outline_row(sec, repose, rd, ratio, omega, cell), **regions_row(sec, repose, rd, omega, cell)}


def _section_cell(run_dir: Path) -> float | None:
    """The analysis's exact section cell (m), from ``options.json``; None where it is not recorded."""
    cell = (_read_json(run_dir / "analysis" / "options.json") or {}).get("resolved", {}).get("section_cell")
    return cell if isinstance(cell, float) else None


def outline_row(section: pd.DataFrame, repose: dict[str, Any], rd: float, ratio: float, omega: float,
                cell: float | None) -> dict[str, float]:
    """The outline of the flow's columns of a layer row (:func:`drumlig.analyse.surface.outline_of_map`
    at its default threshold, on the analysis's own section cell ``cell``, :func:`_section_cell`):
    its angle, the reach on its line, its far-span shape; NaN where the map gives none, without
    failing the row."""
    try:
        outline = outline_of_map(section, repose, rd, rd / ratio, cell_size=cell) or {}
        on_outline = layer_of_map(section, outline, rd, rd / ratio, omega)
    except (KeyError, ValueError):  # ConfigError is a ValueError
        outline, on_outline = {}, None
    return {"outline_angle": math.nan if outline.get("angle") is None else float(outline["angle"]),
            "outline_gap": outline_gap(outline, repose),
            "reach_outline": on_outline.reach if on_outline is not None else math.nan,
            **surface_far(section, outline, rd, "outline")}


#: The speed limits of the central zone's sensitivity columns, beside the default
#: :data:`drumlig.analyse.regions.CORE_SPEED_FRACTION`: column suffix and fraction of omega Rd.
REGION_SENSITIVITY = {"_f15": 0.15, "_f35": 0.35}


def regions_row(section: pd.DataFrame, repose: dict[str, Any], rd: float, omega: float,
                cell: float | None) -> dict[str, float]:
    """The central zone's columns of a layer row (:func:`drumlig.analyse.regions.bed_regions`; areas
    m^2, radii m): the material, the slow eye (the central zone) and the drum's plug at the default
    speed limit, and the two at those of :data:`REGION_SENSITIVITY`; NaN where the map gives none
    (no bulk in ``repose``, a cell unlike the map's), without failing the row."""
    keys = ["material_area", "slow_area", "slow_radius", "plug_area", "plug_radius"] + [
        f"{k}{suffix}" for suffix in REGION_SENSITIVITY for k in ("slow_area", "plug_area")]
    bulk = repose.get("bulk")
    try:  # bed_regions refuses a missing or non-numeric bulk (a ConfigError)
        regions = bed_regions(section, bulk, omega, rd, cell_size=cell)
        out = {k: getattr(regions, k) for k in keys[:5]}
        for suffix, fraction in REGION_SENSITIVITY.items():
            other = bed_regions(section, bulk, omega, rd, speed_fraction=fraction, cell_size=cell)
            out |= {f"slow_area{suffix}": other.slow_area, f"plug_area{suffix}": other.plug_area}
    except (KeyError, ValueError, DrumligError):  # ConfigError is a ValueError
        return dict.fromkeys(keys, math.nan)
    return out


#: The fewest far-span columns :func:`surface_far` needs on each side of the axis.
FAR_SIDE_COLUMNS = 2


def surface_far(section: pd.DataFrame, repose: dict[str, Any], rd: float, name: str = "surface") -> dict[str, float]:
    """The free surface's shape (:mod:`drumlig.analyse.surface`) on the columns clear of the
    paper's largest pipe (C0, Rp = 0.3 Rd) by the half cell the repose fit keeps from a pipe,
    the same columns at every pipe, so that pipes compare (the rms, S and bow in m, the largest
    step between neighbouring columns); NaN when fewer than five such columns have a surface, or
    fewer than :data:`FAR_SIDE_COLUMNS` on either side of the axis (the others lie against the
    wall). ``repose`` is ``repose.json`` or the outline (:func:`outline_of_map`, ``name``
    "outline"), keyed alike; ``name`` prefixes the columns."""
    xs = np.unique(section["x"].to_numpy(float))
    half = 0.5 * float(np.min(np.diff(xs))) if xs.size > 1 else 0.0
    shape = shape_of_repose(repose, rd / min(CONFIGS.values()) + half)
    keys = [f"{name}_{k}_far" for k in ("rms", "s", "bow", "columns", "step")]
    if shape is None or shape.side_columns < FAR_SIDE_COLUMNS:
        return dict.fromkeys(keys, math.nan)
    return dict(zip(keys, (shape.residual, shape.s, shape.bow, shape.n_columns, shape.largest_step)))


#: The second, near-pipe reading of the reach: two normals that pass this far (in drum radii:
#: 1 cm, 1.25 bead diameters in the paper's drum) from the pipe's wall, one on either side.
#: Chosen after the far-field reading (:data:`drumlig.analyse.layer.OFFSET_FRACTIONS`) failed at
#: C1, so it is a sensitivity of the rule to where the depth is read, not the rule's test.
NEAR_CLEARANCE = 0.05


def near_offsets(ratio: float) -> tuple[float, float]:
    """The near-pipe normals' offsets along the surface, in drum radii, for Rd/Rp = ``ratio``."""
    x = round(1.0 / ratio + NEAR_CLEARANCE, 12)
    return (-x, x)


def _normalise(summary: pd.DataFrame) -> pd.DataFrame:
    df = summary.copy()
    for col in ("froude", "rpm", "beta", "ratio", "zone1_peak", "zone2_peak", "zone3_extent", "zone1_angle",
                "zone2_angle", "zone1_peak_std", "zone2_peak_std", "cpu_s", "seed"):
        df[col] = pd.to_numeric(df[col], errors="coerce") if col in df.columns else np.nan
    if "config" not in df.columns:
        df["config"] = None
    inv = {round(v, 6): k for k, v in CONFIGS.items()}
    df["config"] = [c if isinstance(c, str) and c else inv.get(round(float(r), 6)) if pd.notna(r) else None
                    for c, r in zip(df["config"], df["ratio"])]
    df.loc[df["rpm"].isna() & df["froude"].notna(), "rpm"] = (
        np.sqrt(df["froude"] * G / DRUM_RADIUS) * 60 / (2 * np.pi))
    df["rpm"] = df["rpm"].round(6)
    df["beta"] = df["beta"].round(6)
    for col in ("status", "regime", "fidelity"):
        if col not in df.columns:
            df[col] = None
    df["uncertain"] = [_bool(v) for v in df["uncertain"]] if "uncertain" in df.columns else None
    ok = df["status"].isin(["analysed", "cached"]) if df["status"].notna().any() else pd.Series(True, index=df.index)
    df["has_call"] = ok & df["regime"].isin(REGIMES)
    return df


def certain(uncertain: pd.Series) -> pd.Series:
    """True where a call's ``uncertain`` flag is recorded False: a flag not recorded (a summary
    of an older rule) counts as uncertain."""
    return uncertain.map(lambda v: v is False)


def called_runs(summary: pd.DataFrame) -> pd.DataFrame:
    """The runs of ``summary`` with a regime call, with a ``certain`` column (:func:`certain`)."""
    df = _normalise(summary) if "has_call" not in summary.columns else summary
    df = df[df["has_call"]]
    return df.assign(certain=certain(df["uncertain"]))


def _overlay_regimes(df: pd.DataFrame, path: Path, notes: list[str]) -> pd.DataFrame:
    """Lay recomputed calls (bench/recompute_regimes.py --csv) over a summary's, by run name."""
    rec = pd.read_csv(path)
    rec = rec.drop_duplicates("run").set_index("run")
    cols = {"regime": "regime", "rule": "rule", "uncertain": "uncertain", "margin_s_low": "margin_s_low",
            "margin_s_high": "margin_s_high", "second_regime": "second_regime"}
    hit = df["run"].isin(rec.index)
    n = int(hit.sum())
    for src, dst in cols.items():
        if src in rec.columns:
            old = df[dst].astype(object) if dst in df.columns else pd.Series(None, index=df.index, dtype=object)
            df[dst] = df["run"].map(rec[src]).astype(object).where(hit, old)
    notes.append(f"regime calls of {n} of {len(df)} runs replaced by the recomputed calls of {path.name}")
    return df


def load_study(src: str | Path, regimes: str | Path | None = None, assume_fidelity: str | None = None,
               fidelity: str | None = None, one_fidelity: bool = True) -> Study:
    """A folder of runs, a collected summary.csv (+ profiles.csv beside it) or a bare summary."""
    src = Path(src)
    notes: list[str] = []
    profiles: list[pd.DataFrame] = []
    layer_table: pd.DataFrame | None = None
    if src.is_dir():
        summary_path = src / "summary.csv"
        if not summary_path.is_file():
            raise SystemExit(f"{src} has no summary.csv: run `drumlig analyse {src}` first")
        summary = pd.read_csv(summary_path)
        extra = []
        for run in summary["run"]:
            info, prof = read_run_folder(src / str(run))
            extra.append(info)
            if prof is not None:
                profiles.append(prof.assign(run=run))
        for col in ("seed", "fidelity", "fidelity_knobs", "trim", "state", "cpu_s", "cpu_unrecorded_s"):
            summary[col] = [e.get(col) for e in extra]
    else:
        summary = pd.read_csv(src)
        side = src.with_name("profiles.csv")
        layers = src.with_name(LAYER_FILE)
        if layers.is_file():
            layer_table = pd.read_csv(layers)
        if side.is_file():
            profiles.append(pd.read_csv(side))
        else:
            notes.append(f"{src.name} comes without profiles.csv: no per-bin ring profiles, so the profile "
                         "figures (4, 5, 7, 9, 10) and the profile-based rows cannot be drawn from it")
    if regimes is not None:
        summary = _overlay_regimes(summary, Path(regimes), notes)
    if assume_fidelity is not None:
        if "fidelity" not in summary.columns or summary["fidelity"].isna().all():
            summary["fidelity"] = assume_fidelity
            notes.append(f"fidelity not recorded in the source: taken as '{assume_fidelity}' (--assume-fidelity)")
    df = _normalise(summary)
    if df["fidelity"].isna().all():
        df["fidelity"] = "unrecorded"
    found = sorted(df["fidelity"].astype(str).unique())
    if fidelity is not None:
        keep = df["fidelity"].astype(str) == fidelity
        if (~keep).any():
            notes.append(f"{int((~keep).sum())} run(s) at another fidelity left out (--fidelity {fidelity})")
        df = df[keep]
    elif len(found) > 1 and one_fidelity:
        top = df["fidelity"].astype(str).value_counts().index[0]
        notes.append(f"several fidelities ({', '.join(found)}): only '{top}' is used; choose with --fidelity")
        df = df[df["fidelity"].astype(str) == top]
    prof = pd.concat(profiles, ignore_index=True) if profiles else None
    if prof is not None:
        prof = prof[prof["run"].isin(df["run"])]
    if layer_table is not None:
        keys = ["run", "config", "rpm", "froude", "beta", "ratio", "regime", "uncertain", "under_share"]
        layer_table = layer_table.merge(df.reindex(columns=keys), on="run", how="inner")
    return Study(df.reset_index(drop=True), prof, str(src), notes, layer_table)


def collect(runs: Path, out: Path) -> dict[str, Any]:
    """summary.csv (the study summary with seed, fidelity and CPU per run) and profiles.csv of the
    runs with a regime call or whose engine has stopped (done, failed or interrupted: a folder
    never started or still running is left out), into ``out`` (written atomically): the
    campaign's state, small enough to commit.

    What ``out`` already holds is the record and is kept: a run the folder no longer has (a
    session's disk lost, a campaign split over machines) stays as collected before, and a run
    the folder has again without a call (rendered anew, not yet run) does not replace a row that
    has one. Every other run of the folder replaces its old row."""
    # every fidelity is kept: a collected table is the record; its readers choose
    if not (runs / "summary.csv").is_file():
        raise SystemExit(f"{runs} has no summary.csv: run `drumlig analyse {runs}` first")
    full = pd.read_csv(runs / "summary.csv")
    folders = {str(r): read_run_folder(runs / str(r)) for r in full["run"]}
    for col in ("seed", "fidelity", "fidelity_knobs", "trim", "state", "cpu_s", "cpu_unrecorded_s"):
        full[col] = [folders[str(r)][0].get(col) for r in full["run"]]
    # a folder rendered ahead of its turn, or still running, is not yet part of the record; a
    # row with a call always is (its status.json may be lost, or stale after a hard kill)
    state = full["state"]
    stopped = state.notna() & (state != "running")
    full = full[stopped.to_numpy() | _normalise(full)["has_call"].to_numpy()].reset_index(drop=True)
    full["path"] = [f"RUNS/{r}" for r in full["run"]]  # no path of the machine it ran on
    profs = []
    for r in full["run"]:
        p = folders[str(r)][1]
        if p is not None:
            keep = [c for c in PROFILE_COLUMNS if c in p.columns]
            profs.append(p[keep].assign(run=r))
    table = pd.concat(profs, ignore_index=True) if profs else pd.DataFrame(columns=["run"] + PROFILE_COLUMNS)
    layers = pd.DataFrame([r for r in (layer_row(runs / str(run), folders[str(run)][0].get("scene"))
                                       for run in full["run"]) if r], columns=LAYER_COLUMNS)
    full, sides, carried = _merge_record(full, {"profiles.csv": table, LAYER_FILE: layers}, out)
    table, layers = sides["profiles.csv"], sides[LAYER_FILE].sort_values("run", kind="stable")
    out.mkdir(parents=True, exist_ok=True)
    write_csv_atomic(layers, out / LAYER_FILE)
    write_csv_atomic(full, out / "summary.csv")
    write_csv_atomic(table[["run"] + [c for c in table.columns if c != "run"]], out / "profiles.csv")
    info = {"runs": int(len(full)), "analysed": int(_normalise(full)["has_call"].sum()), "profiles": int(table["run"].nunique()),
            "layers": int(len(layers)),
            "carried_from_record": carried,
            "cpu_s": _cpu_total(full),
            "cpu_unrecorded_s": _unrecorded_total(full),
            "fidelities": sorted(full["fidelity"].dropna().astype(str).unique().tolist())}
    write_atomic(out / "collected.json", json.dumps(info, indent=2) + "\n")
    return info


def _merge_record(new: pd.DataFrame, sides: dict[str, pd.DataFrame],
                  out: Path) -> tuple[pd.DataFrame, dict[str, pd.DataFrame], int]:
    """``new`` (summary rows of a folder of runs) laid over the record already collected in
    ``out``; returns it merged, its per-run side tables merged, and how many old rows were carried.

    ``sides`` maps a file of the record (``profiles.csv``, :data:`LAYER_FILE`) to the folder's rows
    for it (a ``run`` column). Each side follows its run's summary row: the record's rows for the
    runs it keeps, the folder's for the runs the folder replaces, so an old profile or depth never
    stands beside a new call."""
    old_path = out / "summary.csv"
    if not old_path.is_file():
        return new, sides, 0
    old = pd.read_csv(old_path)
    old_called = set(old.loc[_normalise(old)["has_call"].to_numpy(), "run"].astype(str))
    new_called = set(new.loc[_normalise(new)["has_call"].to_numpy(), "run"].astype(str))
    # an old row goes only when the folder brings that run back with as much: a call, or no call against none
    replaced = {r for r in new["run"].astype(str) if r in new_called or r not in old_called}
    keep_old = old[~old["run"].astype(str).isin(replaced)]
    new = new[new["run"].astype(str).isin(replaced)]
    merged = pd.concat([keep_old, new], ignore_index=True).sort_values("run", kind="stable")
    kept_runs = set(keep_old["run"].astype(str))
    merged_sides = {}
    for name, table in sides.items():
        record = pd.read_csv(out / name) if (out / name).is_file() else table.iloc[:0]
        merged_sides[name] = pd.concat([record[record["run"].astype(str).isin(kept_runs)],
                                        table[table["run"].astype(str).isin(replaced)]], ignore_index=True)
    return merged.reset_index(drop=True), merged_sides, int(len(keep_old))


# ----------------------------------------------------------------------------------- stages 2, 3




def extension(summary: pd.DataFrame) -> tuple[list[dict[str, Any]], list[str]]:
    """Stage 2: beta 3 and 4 for each (pipe, speed) column whose calls at beta <= 2 hold no
    *certain* MU (an uncertain MU does not close a column: the boundary must be bracketed by a
    call that stands), once every beta of stage 1 has a call; earlier, a column is pending.
    A call without a recorded flag (a summary of an older rule) counts as uncertain. Points whose
    surface would leave the drum (|beta Rp| >= Rd) are left out and said."""
    df = called_runs(summary)  # a point without a call counts as not run
    tables, lines = [], []
    for config in CONFIGS:
        for rpm in RPMS:
            column = df[(df["config"] == config) & np.isclose(df["rpm"], rpm)]
            called, ext = column[column["beta"] <= 2 + 1e-9], column[column["beta"] > 2 + 1e-9]
            certain_mu = called[(called["regime"] == "MU") & called["certain"]]
            have = {round(b, 3) for b in called["beta"]}
            missing = [b for b in BETAS if round(b, 3) not in have]
            label = f"{config} {rpm:g} rpm"
            if not certain_mu.empty:
                lines.append(f"{label}: MU at beta {min(certain_mu['beta']):g}: no extension")
                continue
            if missing:
                ahead = "".join(f"; beta {_tag(r.beta)} {r.regime}" + ("" if r.certain else " (uncertain)")
                                + " run ahead" for r in ext.sort_values("beta").itertuples())
                lines.append(f"{label}: pending ({len(missing)} of {len(BETAS)} betas without a call: "
                             f"{', '.join(_tag(b) for b in missing)}{ahead})")
                continue
            why = "no MU by beta 2" if called[called["regime"] == "MU"].empty else "only uncertain MU by beta 2"
            ext_mu = ext[(ext["regime"] == "MU") & ext["certain"]]
            if not ext_mu.empty:
                lines.append(f"{label}: {why}; MU at beta {min(ext_mu['beta']):g} (stage 2): no further extension")
                continue
            left = [b for b in EXTENSION_BETAS if not fits(config, b)]
            leaves = f" (beta {', '.join(_tag(b) for b in left)} leaves the drum)" if left else ""
            # a stage-2 point counts as run once it has a call (a failed one is planned again)
            run = {round(b, 3) for b in ext["beta"]}
            todo = [b for b in EXTENSION_BETAS if fits(config, b) and round(b, 3) not in run]
            tables += [_point_table(config, rpm, b) for b in todo]
            if todo:
                lines.append(f"{label}: {why}: extend to beta {', '.join(_tag(b) for b in todo)}{leaves}")
                continue
            calls = ", ".join(f"beta {_tag(r.beta)} {r.regime}" + ("" if r.certain else " (uncertain)")
                              for r in ext.sort_values("beta").itertuples())
            all_bf = bool((ext["regime"] == "BF").all() and ext["certain"].all())
            lines.append(f"{label}: {why}; stage 2 run ({calls})"
                         + (": the column is Biflow up to the grid's last fill (bracket steps past it)" if all_bf else "") + leaves)
    return tables, lines


#: The steps of :func:`bracketing` beyond the grid: up in whole units of beta, as stage 2 does;
#: down in halves, as stage 1 does (the bed is shallow there and a run cheap).
BRACKET_STEP_UP = 1.0
BRACKET_STEP_DOWN = 0.5


def bracketing(summary: pd.DataFrame) -> tuple[list[dict[str, Any]], list[str]]:
    """One step outward wherever a column's end regime has not been reached: the boundaries the
    map reports must be bracketed by runs on both sides, and the drum allows |beta| < Rd/Rp.

    Per (pipe, speed) column whose stage 1 is whole (the others are counted in one line): above, once stage 2 has run (or left the
    drum) without a certain MU, the next beta past the highest call (:data:`BRACKET_STEP_UP`);
    below, without a certain MD, the next beta past the lowest (:data:`BRACKET_STEP_DOWN`).
    An uncertain end call waits for its second seed (``rerun-uncertain``); a point uncertain at
    both is stepped past. Each step depends on the last call, so this is run again after each,
    until it plans nothing.
    """
    df = called_runs(summary)
    tables, lines, waiting = [], [], 0
    for config in CONFIGS:
        for rpm in RPMS:
            column = df[(df["config"] == config) & np.isclose(df["rpm"], rpm)].sort_values("beta")
            label = f"{config} {rpm:g} rpm"
            have = {round(b, 3) for b in column["beta"]}
            if any(round(b, 3) not in have for b in BETAS):
                waiting += 1
                continue
            for side, end_regime, step in (("above", "MU", BRACKET_STEP_UP), ("below", "MD", -BRACKET_STEP_DOWN)):
                if ((column["regime"] == end_regime) & column["certain"]).any():
                    continue
                if step > 0 and any(fits(config, b) and round(b, 3) not in have for b in EXTENSION_BETAS):
                    lines.append(f"{label} {side}: stage 2 first (extend)")
                    continue
                end_beta = float(column["beta"].max() if step > 0 else column["beta"].min())
                end = column[np.isclose(column["beta"], end_beta)]
                where = (f"{label} {side}: {end_regime} not reached by beta {_tag(end_beta)} "
                         f"({'/'.join(end['regime'])}")
                if not end["certain"].all():
                    # one uncertain run waits for its second seed; a point still uncertain after
                    # it is for a higher fidelity, and the step past it brackets the boundary meanwhile
                    if len(end) < 2:
                        lines.append(f"{where}, uncertain): rerun-uncertain first")
                        continue
                    where += f", uncertain at {int((~end['certain']).sum())} of {len(end)} seeds"
                nxt = end_beta + step
                if not fits(config, nxt):
                    lines.append(f"{where}): beta {_tag(nxt)} leaves the drum: none at any fill it allows")
                    continue
                tables.append(_point_table(config, rpm, nxt))
                lines.append(f"{where}): run beta {_tag(nxt)}")
    if waiting:
        lines.append(f"{waiting} column(s) wait for their stage 1 (pending)")
    return tables, lines


#: The order in which the campaign's points are worth having, for a campaign that runs over
#: several sessions: the C2 columns first (Fig. 3's C2 panel and Figs. 4-9), then C1 and C3 at
#: 20 rpm (Fig. 10), then the rest of Fig. 3; inside each, the betas of the profile figures
#: (1, 0.5, 0) before the others, and the cheaper (faster) drum speeds first.
PRIORITY_BETAS = (1.0, 0.5, 0.0, 1.5, -0.5, 2.0, -1.0)


def _priority(t: dict[str, Any]) -> tuple:
    config, rpm, beta = t["geometry"]["config"], t["motion"]["rpm"], t["fill"]["beta"]
    group = 0 if config == "C2" else 1 if (config in ("C1", "C3") and math.isclose(rpm, 20.0)) else 2
    b = PRIORITY_BETAS.index(beta) if beta in PRIORITY_BETAS else len(PRIORITY_BETAS)
    return (group, b, -rpm, list(CONFIGS).index(config))


def pending_points(summary: pd.DataFrame | None) -> list[dict[str, Any]]:
    """The stage-1 points without a call in ``summary`` (None: all of them), most wanted first
    (:data:`PRIORITY_BETAS`): what a session renders next when the runs of an earlier one are
    gone but its collected summary is committed."""
    have: set[tuple] = set()
    if summary is not None:
        called = called_runs(summary)
        have = {_point_key(c, r, b) for c, r, b in zip(called["config"], called["rpm"], called["beta"])}
    todo = [t for t in plan_points()
            if _point_key(t["geometry"]["config"], t["motion"]["rpm"], t["fill"]["beta"]) not in have]
    return sorted(todo, key=_priority)


def _point_key(config: str, rpm: float, beta: float) -> tuple[str, float, float]:
    return config, round(float(rpm), 3), round(float(beta), 3)


def rerun_selection(summary: pd.DataFrame, seed: int = SECOND_SEED, at_fidelity: str | None = None,
                    higher: pd.DataFrame | None = None) -> tuple[list[dict[str, Any]], list[str]]:
    """The runs to repeat: every call flagged uncertain at a second seed, unless its point already
    has a run at ``seed``; and points whose seeds disagree or stay uncertain at both, for a higher
    fidelity, unless ``higher`` (the collected record of the higher-fidelity reruns) already has a
    call for the point: at ``at_fidelity`` when it is given, at any fidelity otherwise.

    Returns the grid tables and one line per point. The tables are the second-seed runs, or, with
    ``at_fidelity`` (a preset name, rendered by ``drumlig sweep --fidelity``), the points for the
    higher fidelity instead: one grid file never mixes the two, since the preset is the sweep's.
    """
    if at_fidelity is not None:
        get_fidelity(at_fidelity)  # ConfigError naming the presets
    own = set(summary["fidelity"].dropna().astype(str)) if "fidelity" in summary else set()
    done_higher = _higher_calls(higher, at_fidelity, own)
    tables, lines = [], []
    for (config, rpm, beta), grp in called_runs(summary).groupby(["config", "rpm", "beta"], sort=True):
        seeds = set(pd.to_numeric(grp["seed"], errors="coerce").dropna().astype(int))
        unsure = ~grp["certain"]
        label = f"{config} {rpm:g} rpm beta {beta:g}"
        if len(grp) >= 2:
            if grp["regime"].nunique() > 1 or unsure.all():
                found, settled, ran = done_higher.get(_point_key(config, rpm, beta), ("", False, frozenset()))
                # every preset above the campaign's run and none certain: nothing higher is left to run
                exhausted = bool(found) and not settled and not presets_above(set(own) | ran)
                # at a named preset, a call there is done; for progress only a certain call settles the point
                done = bool(found) and (at_fidelity is not None or settled or exhausted)
                status = "rerun at a higher fidelity" + (f" -> {at_fidelity}" if at_fidelity else "")
                if found:
                    status = f"run at {found}" + ("" if done else f"; still uncertain: {status}")
                if exhausted:
                    status += ("; uncertain up to the highest preset, so a point on a boundary: its calls' "
                               "reasons say why (docs/regime.md)")
                lines.append(f"{label}: seeds {sorted(seeds)} give {'/'.join(grp['regime'])}"
                             f"{' (all uncertain)' if unsure.all() else ''}: {status}")
                if at_fidelity and not done:
                    tables.append(_point_table(config, rpm, beta))
            continue
        if at_fidelity or not unsure.any() or seed in seeds:
            continue
        row = grp.iloc[0]
        name = f"{row['run']}_seed{seed}"
        tables.append({"name": name, **_point_table(config, rpm, beta, {"numerics": {"seed": int(seed)}})})
        reason = "no uncertain flag recorded" if row["uncertain"] is None else "uncertain"
        lines.append(f"{label}: {row['regime']} ({reason}) -> {name}")
    return tables, lines


def _higher_calls(higher: pd.DataFrame | None, fidelity: str | None,
                  own: set[str] = frozenset()) -> dict[tuple, tuple[str, bool, frozenset[str]]]:
    """The points ``higher`` has a call for (at ``fidelity``, or at any but the campaign's own
    fidelities ``own`` with None), each with its calls as text ("standard: BF (uncertain)"),
    whether one of them is certain, and the presets they were run at."""
    if higher is None or higher.empty:
        return {}
    found: dict[tuple, list] = {}
    for r in called_runs(higher).itertuples():
        fid = str(r.fidelity)
        if (fidelity is None and fid not in own) or fid == fidelity:
            found.setdefault(_point_key(r.config, r.rpm, r.beta), []).append(
                (f"{fid}: {r.regime}{'' if r.certain else ' (uncertain)'}", bool(r.certain), fid))
    return {k: ("; ".join(t for t, _, _ in v), any(c for _, c, _ in v), frozenset(f for _, _, f in v))
            for k, v in found.items()}


def presets_above(fidelities: Iterable[str]) -> list[str]:
    """drumlig's presets above the highest of ``fidelities`` (draft < fast < standard < paper):
    what a point uncertain at those can still be rerun at. Labels with knobs ("fast +x=1") count
    as their preset; none known: all presets."""
    ladder = list(FIDELITIES)
    ranks = [ladder.index(f.split()[0]) for f in fidelities if f.split() and f.split()[0] in ladder]
    return ladder[max(ranks) + 1:] if ranks else ladder


# ----------------------------------------------------------------------------------- per point


def seed_mean(values: pd.Series, spreads: pd.Series) -> tuple[float, float]:
    """The mean over a point's seeds and its error: the runs' own spreads (root mean square) and,
    with several seeds, the spread between them, in quadrature (the error of one run)."""
    seed_sd = float(values.std(ddof=1)) if values.notna().sum() > 1 else 0.0
    return float(values.mean()), float(math.sqrt(float((spreads**2).mean()) + seed_sd**2))


def points(study: Study) -> pd.DataFrame:
    """One row per (pipe, speed, beta): seeds averaged; error bars from the revolution spread and,
    with several seeds, the seed spread (in quadrature); the call, or 'split' when seeds disagree."""
    rows = []
    for (config, rpm, beta), grp in study.called.groupby(["config", "rpm", "beta"], sort=True):
        r: dict[str, Any] = {"config": config, "rpm": rpm, "beta": beta, "ratio": float(grp["ratio"].iloc[0]),
                             "froude": float(grp["froude"].mean()), "n_seeds": len(grp),
                             "runs": ",".join(map(str, grp["run"]))}
        for m, err in (("zone1_peak", "zone1_peak_std"), ("zone2_peak", "zone2_peak_std"),
                       ("zone3_extent", None), ("zone1_angle", None), ("zone2_angle", None)):
            v = grp[m].astype(float)
            rev = grp[err].astype(float).fillna(0.0) if err else pd.Series(WIDTH_ERR if m == "zone3_extent" else
                                                                              BIN_WIDTH / 2, index=grp.index)
            r[m], r[m + "_err"] = seed_mean(v, rev)
        share = pd.to_numeric(grp.get("under_share", pd.Series(math.nan, index=grp.index)), errors="coerce")
        r["under_share"] = float(share.mean()) if share.notna().any() else math.nan
        regimes = set(grp["regime"])
        r["regime"] = regimes.pop() if len(regimes) == 1 else "split"
        r["uncertain"] = bool((~certain(grp["uncertain"])).any()) or r["regime"] == "split"
        r["uncertain_recorded"] = bool(grp["uncertain"].notna().all())
        rows.append(r)
    cols = ["config", "rpm", "beta", "ratio", "froude", "n_seeds", "runs"] + [
        c for m in ("zone1_peak", "zone2_peak", "zone3_extent", "zone1_angle", "zone2_angle") for c in (m, m + "_err")
    ] + ["under_share", "regime", "uncertain", "uncertain_recorded"]
    return pd.DataFrame(rows, columns=cols)


def point_profile(study: Study, runs: Iterable[str]) -> pd.DataFrame | None:
    """The mean ring profile of a point's runs (seeds), with revolution and seed spread in quadrature."""
    if study.profiles is None:
        return None
    sub = study.profiles[study.profiles["run"].isin(list(runs))]
    if sub.empty:
        return None
    out = []
    for b, grp in sub.groupby("bin", sort=True):
        r = {"bin": b}
        for c in ("theta_lo", "theta_hi", "theta_mid"):
            r[c] = float(grp[c].iloc[0])
        for q in ("speed_scaled", "packing", "v_theta", "count"):
            if q not in grp:
                continue
            std = grp[q + "_std"].astype(float).fillna(0.0) if q + "_std" in grp else pd.Series(0.0, index=grp.index)
            r[q], r[q + "_std"] = seed_mean(grp[q].astype(float), std)
        out.append(r)
    return pd.DataFrame(out)


#: The under-share thresholds of the regime call (drumlig's defaults: MU below S_LOW, MD above S_HIGH).
S_LOW, S_HIGH = RegimeOptions().s_low, RegimeOptions().s_high


def share_threshold(kind: str) -> float:
    """The under share at which a boundary ``'A|B'`` lies, whichever way round: S_LOW between
    BF and MU, S_HIGH between MD and BF; NaN for MD|MU, which no single threshold separates."""
    return {frozenset(("BF", "MU")): S_LOW, frozenset(("MD", "BF")): S_HIGH}.get(frozenset(kind.split("|")), math.nan)


def boundaries(pts: pd.DataFrame) -> pd.DataFrame:
    """Regime changes along beta in each (pipe, speed) column: the midpoint between the two calls
    and half their distance as its error bar; and ``beta_iso``, where the under share crosses the
    call's threshold (:func:`share_threshold`) on a straight line between the two points: a
    sharper estimate where s is near straight over the step, with no error bar of its own (it lies
    inside the bracket by construction); NaN where the two shares do not straddle the threshold,
    e.g. a call made by the second criterion."""
    rows = []
    for (config, rpm), col in pts[pts["regime"].isin(REGIMES)].groupby(["config", "rpm"], sort=True):
        col = col.sort_values("beta")
        b, reg, uns = col["beta"].to_numpy(float), col["regime"].to_list(), col["uncertain"].to_list()
        s = col["under_share"].to_numpy(float)
        for i in range(len(b) - 1):
            if reg[i] != reg[i + 1]:
                kind = f"{reg[i]}|{reg[i + 1]}"
                rows.append({"config": config, "rpm": rpm, "ratio": float(col["ratio"].iloc[0]),
                             "froude": float(col["froude"].iloc[0]), "lower": reg[i], "upper": reg[i + 1],
                             "kind": kind, "beta": (b[i] + b[i + 1]) / 2,
                             "err": (b[i + 1] - b[i]) / 2, "sd": (b[i + 1] - b[i]) / math.sqrt(12.0),
                             "beta_iso": _crossing(b[i:i + 2], s[i:i + 2], share_threshold(kind)),
                             "uncertain": bool(uns[i] or uns[i + 1])})
    return pd.DataFrame(rows, columns=["config", "rpm", "ratio", "froude", "lower", "upper", "kind", "beta", "err",
                                       "sd", "beta_iso", "uncertain"])


def _boundary_text(r: Any) -> str:
    """One boundary of :func:`boundaries` in words: its bracket, and where s crosses the threshold."""
    iso = f" (s crosses {share_threshold(r.kind):g} at {r.beta_iso:.2f})" if np.isfinite(r.beta_iso) else ""
    return f"{r.config} {r.rpm:g} rpm: {_fmt_err(r.beta, r.err)}{iso}"


def _crossing(b: np.ndarray, s: np.ndarray, level: float) -> float:
    """Where the straight line through ``(b[0], s[0])`` and ``(b[1], s[1])`` reaches ``level``;
    NaN unless the two values straddle it."""
    if not (np.all(np.isfinite(s)) and np.isfinite(level)) or (s[0] - level) * (s[1] - level) > 0 or s[0] == s[1]:
        return math.nan
    return float(b[0] + (level - s[0]) / (s[1] - s[0]) * (b[1] - b[0]))


# ----------------------------------------------------------------------------------- tests of claims


@dataclass
class Trend:
    slope: float
    se: float
    n: int
    groups: int
    dof: int
    how: str

    @property
    def call(self) -> str:
        if self.slope > SIGMAS * self.se:
            return "rises"
        if self.slope < -SIGMAS * self.se:
            return "falls"
        return "flat"

    def text(self, unit: str = "") -> str:
        return (f"slope {self.slope:.3g} +- {SIGMAS * self.se:.2g}{unit} ({SIGMAS:g} s.e., {self.how}; "
                f"{self.n} points in {self.groups} series)")


def pooled_trend(df: pd.DataFrame, x: str, y: str, err: str | None, by: Sequence[str],
                 min_x: int = 3) -> Trend | None:
    """One common slope of ``y`` on ``x`` with a free intercept per series ``by`` (fixed effects).

    Series with fewer than ``min_x`` distinct x are dropped. The standard error is the larger of
    the residual scatter's (needs a degree of freedom) and the error bars' propagated through the
    slope's weights; with no degree of freedom left the error bars alone are used when
    ``min_x <= 2`` (brackets of a boundary), otherwise None (cannot tell)."""
    d = df.dropna(subset=[x, y])
    xs, ys, es, n, groups = [], [], [], 0, 0
    for _, g in d.groupby(list(by), sort=True) if by else [(None, d)]:
        if g[x].nunique() < min_x:
            continue
        xc = g[x].to_numpy(float) - g[x].mean()
        xs.append(xc)
        ys.append(g[y].to_numpy(float) - g[y].mean())
        es.append(g[err].to_numpy(float) if err else np.zeros(len(g)))
        n += len(g)
        groups += 1
    if groups == 0:
        return None
    xc, yc, ec = np.concatenate(xs), np.concatenate(ys), np.nan_to_num(np.concatenate(es))
    sxx = float(np.sum(xc**2))
    if sxx == 0:
        return None
    b = float(np.sum(xc * yc) / sxx)
    se_meas = float(np.sqrt(np.sum((xc / sxx) ** 2 * ec**2)))
    dof = n - groups - 1
    if dof >= 1:
        se_res = float(np.sqrt(np.sum((yc - b * xc) ** 2) / dof / sxx))
        se, how = (se_res, "residual scatter") if se_res >= se_meas else (se_meas, "error bars")
    elif min_x <= 2 and se_meas > 0:
        se, how = se_meas, "error bars (no residual freedom)"
    else:
        return None
    return Trend(b, se, n, groups, dof, how)


@dataclass
class Claim:
    key: str
    section: str
    text: str
    figure: str
    measured: str
    verdict: str
    test: str


def _cannot(n: int, why: str = "") -> str:
    return f"cannot tell ({n} run{'s' if n != 1 else ''}{'; ' + why if why else ''})"


def _trend_claim(key, section, text, figure, pts, x, y, by, expect, xname, test_extra="", min_x=3, unit=""):
    sub = pts.dropna(subset=[y])
    t = pooled_trend(sub, x, y, y + "_err" if y + "_err" in sub else None, by, min_x=min_x)
    test = (f"common slope of {y} on {xname} within series of equal {', '.join(by)}; "
            f"'{expect}' needs the slope {'beyond' if expect != 'flat' else 'within'} "
            f"{SIGMAS:g} standard errors of 0{test_extra}")
    n = int(sub["n_seeds"].sum()) if "n_seeds" in sub.columns else len(sub)
    if t is None:
        return Claim(key, section, text, figure, f"{n} run(s); no series with {min_x} values of {xname}",
                     _cannot(n, f"need {min_x} values of {xname} in one series"), test)
    verdict = "holds" if t.call == expect else "does not hold"
    return Claim(key, section, text, figure, f"{t.call}: {t.text(unit)}", verdict, test)


#: The largest step (m) between neighbouring columns of the outline a curving claim keeps: five
#: section cells, set after measuring on the 17 run folders of 2026-12-25. The outline's far-span
#: steps are 5-17 mm, slope included, but for C1 10 rpm beta 1's 27 mm, where the stream's end
#: falls to the bed by the wall (a surface, seen on its section map); the half-bulk surface's
#: detection jumps are 52-155 mm. The limit lies between the two, to catch a jump of the outline
#: should a stream ever be too dilute for it.
OUTLINE_MAX_STEP = 0.040


def _surface_claims(layers: pd.DataFrame | None, n_runs: int) -> list[Claim]:
    """The two claims on the free surface's curving (:func:`surface_far`): that it grows with Fr,
    and that with a bigger pipe it is there at a lower Fr, i.e. larger at equal Fr and beta.

    The paper judges "curvy" by eye on its snapshots, the outline of the material, and counts the
    pipe's own deflection of the flow in it. So the surface is the outline (at a tenth of the bulk
    solid fraction, :func:`drumlig.analyse.surface.outline_of_map`), not the half-bulk surface of
    the repose fit, which steps down to the bed under a dilute flow; the measure is the whole
    departure from a straight surface, the rms of the outline's heights about their line
    (``outline_rms_far``, mm), on the columns clear of the largest pipe, the same for every pipe;
    the S (odd about the axis, the drum's cascading bend) and the bow (even, where a pipe on the
    axis bends the surface) are listed beside it. Certain calls only."""
    texts = {"curvy_fr": "the surface of the flow becomes curvy as Fr rises (visible in MU)",
             "curvy_pipe": "with bigger pipes the curved surface appears at a lower Fr"}
    have = layers is not None and "outline_rms_far" in layers and layers["outline_rms_far"].notna().any()
    if not have:
        why = ("the record has no outline_rms_far: collect reads it from a run folder's analysis (analyse and "
               "collect the runs again while their folders exist)")
        return [Claim(k, "3.1", t, "Fig. 2, Appendix A", "not measured: " + why, _cannot(n_runs, "no outline_rms_far"),
                      "needs outline_rms_far (collect)") for k, t in texts.items()]
    sel = layers[certain(layers["uncertain"]) & layers["regime"].isin(REGIMES)].dropna(subset=["outline_rms_far"])
    n_have = len(sel)
    step = pd.to_numeric(sel.get("outline_step_far", pd.Series(np.nan, index=sel.index)), errors="coerce")
    stepped, sel = sel[step > OUTLINE_MAX_STEP], sel[~(step > OUTLINE_MAX_STEP)]
    sel = sel.assign(curve_mm=1e3 * sel["outline_rms_far"], s_mm=1e3 * sel["outline_s_far"],
                     bow_mm=1e3 * sel["outline_bow_far"])
    pts = (sel.groupby(["config", "rpm", "beta"], as_index=False)
           .agg(froude=("froude", "mean"), ratio=("ratio", "mean"), curve_mm=("curve_mm", "mean"),
                s_mm=("s_mm", "mean"), bow_mm=("bow_mm", "mean"), n_seeds=("run", "size")))
    pts["pipe"] = 1.0 / pts["ratio"].astype(float)
    extra = ("; the curving is the rms distance (mm) of the outline of the flow (the free surface at 0.1 of the bulk "
             "solid fraction, drumlig.analyse.surface) from its straight line, on the columns at 0.3 Rd < |x| < 0.6 Rd "
             "(clear of the largest pipe, the same at every pipe); listed as rms [S, bow], the cubic's Legendre P3 and "
             f"P2 coefficients (mm); certain calls of every regime pooled (the paper sees it best in MU); {n_have} of "
             f"{n_runs} runs have it (the runs collected since collect reads it)"
             + (f"; left out, {len(stepped)} whose outline steps by more than {1e3 * OUTLINE_MAX_STEP:.0f} mm between "
                f"neighbouring columns: {', '.join(stepped['run'])}" if len(stepped) else ""))
    out = []
    for key, x, by, xname in (("curvy_fr", "froude", ["config", "beta"], "Fr"),
                              ("curvy_pipe", "pipe", ["rpm", "beta"], "Rp/Rd")):
        c = _trend_claim(key, "3.1", texts[key], "Fig. 2, Appendix A", pts, x, "curve_mm", by, "rises", xname,
                         extra + ("; at equal speed and beta, larger with the bigger pipe" if key == "curvy_pipe" else ""),
                         unit=f" mm per unit {xname}")
        listed = "; ".join(
            f"{' '.join(_series_label(k, v) for k, v in zip(by, vals))}: "
            + ", ".join(f"{_x_label(x, r)} {r.curve_mm:.1f} [{r.s_mm:+.1f}, {r.bow_mm:+.1f}]"
                        for r in g.sort_values(x).itertuples())
            for vals, g in pts.groupby(by, sort=True) if g[x].nunique() >= 3)
        out.append(replace(c, measured=c.measured + (f" (mm: {listed})" if listed else "")))
    return out


CENTRAL_TEXT = "the central zone shrinks as beta drops while the moving band at the drum's edge widens"
#: The columns the central-zone claim needs in the layer table.
CENTRAL_COLUMNS = ("material_area", "slow_area", *(f"slow_area{sfx}" for sfx in REGION_SENSITIVITY))


def _central_claim(layers: pd.DataFrame | None, n_runs: int) -> Claim:
    """The claim on the drum's central zone (:mod:`drumlig.analyse.regions`), read in the paper's
    lab frame: the central zone is the bed's slow eye (mean velocity below the speed limit), the
    band the rest of the material. The band holds most of the material, which grows with beta
    (beta is the fill), so areas follow the fill; the sentence's two halves are one statement on
    shares: the eye's share of the material falls as beta drops, so the band's share rises, a
    little against its own size. Holds when the eye's share rises with beta (the common slope
    within series of equal pipe and speed, beyond 2 standard errors). Certain calls of every
    regime, seeds averaged. Listed, not voted: the areas' own trends, the share at the other
    speed limits, and the drum frame's plug (the classic passive region, which lies along the
    wall: no reading of the paper's words)."""
    test = (f"common slope on beta, within series of equal config, rpm, of the central zone's share of the material "
            f"(the slow eye: mean velocity below {CORE_SPEED_FRACTION:g} omega Rd; the material at 0.1 of the bulk "
            "solid fraction); 'rises' (the share shrinking as beta drops, the band's growing) needs the slope beyond "
            "2 standard errors of 0; rule revised on 2026-12-25 after a review, before it the two frames voted "
            "by area (docs/paper-study.md)")
    missing = [c for c in CENTRAL_COLUMNS if layers is None or c not in layers.columns]
    if missing or not layers["slow_area"].notna().any():
        what = missing[0] if missing else "slow_area"
        why = (f"the record has no {what}: collect reads it from a run folder's section map (analyse and collect "
               "the runs again while their folders exist)")
        return Claim("central_beta", "3.1", CENTRAL_TEXT, "Fig. 2, Appendix A", "not measured: " + why,
                     _cannot(n_runs, f"no {what}"), test)
    sel = layers[certain(layers["uncertain"]) & layers["regime"].isin(REGIMES)].dropna(subset=["slow_area"])
    sel = sel[sel["material_area"] > 0]
    cols = [c for c in layers.columns if c in CENTRAL_COLUMNS or c.startswith(("plug_", "slow_radius"))]
    pts = sel.groupby(["config", "rpm", "beta"], as_index=False).agg(
        **{c: (c, "mean") for c in cols}, n_seeds=("run", "size"))
    cm2, by = 1e4, ["config", "rpm"]
    for sfx in [""] + list(REGION_SENSITIVITY):
        pts[f"share{sfx}"] = pts[f"slow_area{sfx}"] / pts["material_area"]
    pts = pts.assign(eye_cm2=cm2 * pts["slow_area"], band_cm2=cm2 * (pts["material_area"] - pts["slow_area"]),
                     material_cm2=cm2 * pts["material_area"])
    share = pooled_trend(pts, "beta", "share", None, by)
    n = int(pts["n_seeds"].sum())
    if share is None:
        return Claim("central_beta", "3.1", CENTRAL_TEXT, "Fig. 2, Appendix A",
                     f"{n} run(s); no series with 3 values of beta", _cannot(n, "need 3 values of beta in one series"), test)
    parts = [f"the eye's share of the material {share.call} with beta: {share.text(' per unit beta')}"]
    side = []
    for sfx, fraction in REGION_SENSITIVITY.items():
        t = pooled_trend(pts, "beta", f"share{sfx}", None, by)
        side.append(f"at {fraction:g} omega Rd {t.call if t else 'n/a'}")
    parts.append("; ".join(side))
    for col, what in (("eye_cm2", "the eye's area"), ("band_cm2", "the band's"), ("material_cm2", "the material's")):
        t = pooled_trend(pts, "beta", col, None, by)
        if t is not None:
            parts.append(f"{what} {t.call}, slope {t.slope:.3g} +- {SIGMAS * t.se:.2g} cm^2 per unit beta")
    parts.append(f"eye share {pts['share'].min():.3f}-{pts['share'].max():.3f} at {len(pts)} points"
                 + (f", mean radius {pts['slow_radius'].min() / DRUM_RADIUS:.2f}-{pts['slow_radius'].max() / DRUM_RADIUS:.2f} Rd"
                    if "slow_radius" in pts and pts["slow_radius"].notna().any() else ""))
    if "plug_area" in pts and pts["plug_area"].notna().any():
        pts["plug_share"] = pts["plug_area"] / pts["material_area"]
        t = pooled_trend(pts, "beta", "plug_share", None, by)
        where = (f", mean radius {pts['plug_radius'].min() / DRUM_RADIUS:.2f}-{pts['plug_radius'].max() / DRUM_RADIUS:.2f} Rd"
                 if "plug_radius" in pts and pts["plug_radius"].notna().any() else "")
        parts.append(f"not voted, the drum frame's plug (turning with the drum; along the wall{where}): share "
                     f"{pts['plug_share'].min():.2f}-{pts['plug_share'].max():.2f}"
                     + (f", {t.call} with beta, slope {t.slope:.3g} +- {SIGMAS * t.se:.2g} per unit beta" if t else ""))
    measured = "; ".join(parts) + f"; {n} of {n_runs} runs (certain calls with a section map)"
    return Claim("central_beta", "3.1", CENTRAL_TEXT, "Fig. 2, Appendix A", measured,
                 "holds" if share.call == "rises" else "does not hold", test)


def _series_label(key: str, value: Any) -> str:
    return str(value) if key == "config" else f"beta {value:g}" if key == "beta" else f"{value:g} rpm"


def _x_label(x: str, r: Any) -> str:
    return f"Fr {r.froude:.3g}" if x == "froude" else f"{r.config}"


#: The share of the calls the flowing layer's reach must predict for the paper's reading of the
#: upper boundary to hold (the others are listed in the row).
REACH_AGREEMENT = 0.9


def _layer_claims(layers: pd.DataFrame) -> list[Claim]:
    """The two claims the flowing layer tests (:func:`layer_row`): that it deepens with Fr, and
    the paper's reading of the upper boundary, that flow passes under the pipe (Biflow) only where
    the downhill flow reaches below the pipe's bottom (the reach, from the lab-frame depth)."""
    by_point = (layers.groupby(["config", "rpm", "beta"], as_index=False)
                .agg(froude=("froude", "mean"), layer_depth=("layer_depth", "mean"), n_seeds=("run", "size")))
    c = _trend_claim("layer_fr", "3.1", "the flowing layers widen with Fr", "flowing-layer.md", by_point, "froude",
                     "layer_depth", ["config", "beta"], "rises", "Fr", "; the flowing layer's depth, where the velocity "
                     f"relative to the drum's rotation falls to {BASE_FRACTION:g} of its peak, on four normals to the fitted "
                     "surface clear of the pipe (drumlig.analyse.layer), at the runs collected with a section map",
                     unit=" m")
    sel, bad, ranges = reach_agreement(layers, "reach")
    test = (f"at beta >= 1, a certain BF call has grains still moving downhill (lab frame) below the pipe's "
            f"bottom (reach = (h + Rp) / zero-velocity depth, mean over the normals, below 1), a certain MU call "
            f"not (above 1); holds when at least {REACH_AGREEMENT:.0%} of the calls do, the others listed")
    text = ("Biflow needs the downhill flow to reach below the pipe's bottom (\"higher depths of the flow have to be "
            "involved for higher pipe sizes in order to mobilize the lower layer at the bottom of the pipe\")")
    if sel.empty:
        reach = Claim("layer_reach", "3.1", text, "flowing-layer.md",
                      "no certain BF or MU call at beta >= 1 with a section map", _cannot(len(layers)), test)
    else:
        meas = _reach_text(sel, bad, ranges, "reach")
        ok = (len(sel) - len(bad)) >= REACH_AGREEMENT * len(sel)
        reach = Claim("layer_reach", "3.1", text, "flowing-layer.md", meas, "holds" if ok else "does not hold", test)
    return [c, reach]


def reach_agreement(layers: pd.DataFrame, column: str) -> tuple[pd.DataFrame, pd.DataFrame, str]:
    """The reach rule on one reading of the reach (``column`` of the layer table): the certain BF
    and MU calls at beta >= 1 that have it, those the rule gets wrong (BF with reach >= 1, MU with
    reach <= 1), and the reach range of each call as text."""
    if column not in layers:
        return layers.iloc[:0], layers.iloc[:0], ""
    sel = layers[(layers["beta"] >= 1 - 1e-9) & layers["regime"].isin(["BF", "MU"])
                 & certain(layers["uncertain"]) & layers[column].notna()]
    fits_call = np.where(sel["regime"] == "BF", sel[column] < 1, sel[column] > 1)
    ranges = "; ".join(f"reach of {g} {sel.loc[sel['regime'] == g, column].min():.2f}-"
                       f"{sel.loc[sel['regime'] == g, column].max():.2f}"
                       for g in ("BF", "MU") if (sel["regime"] == g).any())
    return sel, sel[~fits_call], ranges


def _reach_text(sel: pd.DataFrame, bad: pd.DataFrame, ranges: str, column: str) -> str:
    return (f"{len(sel) - len(bad)} of {len(sel)} calls as the depths predict ({ranges})"
            + ("; exceptions: " + ", ".join(f"{r.config} {r.rpm:g} rpm beta {r.beta:g} ({r.regime}, reach "
                                            f"{getattr(r, column):.2f}, s {r.under_share:.3f})" for r in bad.itertuples())
               if len(bad) else ""))


def layers_markdown(sources: Sequence[tuple[str, Study]]) -> str:
    """The flowing-layer page: per source (the campaign, the cause runs), one row per run with a
    section map: its call, the pipe's bottom, the layer's depth over the normals and the reach."""
    mm = 1000.0
    out = ["# The flowing layer against the pipe", "",
           "Written by `python bench/paper_study.py layers` from the records `collect` keeps "
           f"(`{LAYER_FILE}`; `drumlig.analyse.layer`). Depths below the fitted free surface, on its normals at "
           + ", ".join(f"{o:+g}" for o in LAYER_OFFSETS) + " m along it from its point nearest the axis (clear of",
           "every pipe; a normal whose foot lies outside the drum is left out), in mm: the mean over the normals and",
           "their range.",
           "",
           "- *pipe bottom*: h + Rp, h the distance from the axis to the surface (positive above).",
           "- *zero-velocity depth*: where the lab-frame velocity along the surface turns from downhill to uphill.",
           "  The pipe is fixed in the lab, so grains pass under it only where they still move downhill below its",
           "  bottom: the *reach*, pipe bottom over zero-velocity depth, is below 1. With the surface above the axis,",
           "  the bed's own rotation moves downhill above the axis level, so this depth is at least h.",
           "- *reach at the pipe*: the same ratio, with the zero-velocity depth read on two normals that pass "
           f"{NEAR_CLEARANCE:g} Rd",
           "  (1 cm) from the pipe's wall, one on either side (a sensitivity of where the depth is read; blank for",
           "  rows collected before it was kept).",
           "- *flowing layer*: where the velocity relative to the drum's rigid rotation has fallen to "
           f"{BASE_FRACTION:g} of its peak.",
           "- *outline*: the outline of the flow, the free surface at 0.1 of the bulk solid fraction (the top of the",
           "  material; the fitted surface above is at half the bulk, the top of the dense bed, which steps down to the",
           "  bed under a dilute flow): its angle, the reach on its line, and its heights' rms about their line on the",
           "  columns at 0.3 Rd < |x| < 0.6 Rd (the same at every pipe) with the S and the bow of a cubic fitted to",
           "  them, in mm (`drumlig.analyse.surface`; blank for rows collected before it was kept).",
           "",
           "The maps average the analysed revolutions of one run (2 at `fast`). The figure (`flowing_layer.png`,",
           "`.pdf`, written beside this page) sets the two depths against each other, read far from the pipe",
           "(left) and at it (right): Monoflow-up below the diagonal, Monoflow-down left of the dotted line.", "",
           "![The pipe's bottom against the depth of the downhill flow](flowing_layer.png)", ""]
    for name, study in sources:
        df = study.layers
        if df is None or df.empty:
            out += [f"## {name}", "", "No section map in this record.", ""]
            continue
        df = df.sort_values(["config", "rpm", "beta", "run"])
        for col in ("reach_near", "outline_angle", "reach_outline", "outline_rms_far", "outline_s_far",
                    "outline_bow_far"):
            df = df if col in df else df.assign(**{col: np.nan})
        out += [f"## {name}", "", "| run | pipe, speed, β | call (s) | surface angle, deg | h | pipe bottom | "
                "zero-velocity depth (range) | reach | reach at the pipe | flowing layer (range) | "
                "outline: angle, reach, rms [S, bow] |",
                "|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in df.itertuples():
            unsure = "" if r.uncertain is False else " (uncertain)"
            near = f"{r.reach_near:.2f}" if pd.notna(r.reach_near) else "-"
            out.append(f"| {r.run} | {r.config} {r.rpm:g} rpm β {r.beta:g} | {r.regime}{unsure} ({r.under_share:.3f}) | "
                       f"{r.angle:.1f} | {r.surface_height * mm:.0f} | {r.pipe_bottom_depth * mm:.0f} | "
                       f"{r.zero_depth * mm:.0f} ({r.zero_depth_min * mm:.0f}-{r.zero_depth_max * mm:.0f}) | "
                       f"{r.reach:.2f} | {near} | {r.layer_depth * mm:.0f} ({r.layer_depth_min * mm:.0f}-"
                       f"{r.layer_depth_max * mm:.0f}) | {_outline_cell(r)} |")
        n_runs = len(study.called)
        out += ["", f"{len(df)} of the record's {n_runs} called runs have a section map"
                + (" (the others were collected before `collect` kept one, from folders since gone)."
                   if len(df) < n_runs else "."), ""]
        for c in _layer_claims(df) + _surface_claims(df, n_runs):
            if not c.verdict.startswith("cannot tell"):
                out += [f"- **{c.text}**: {c.verdict}. {c.measured}."]
        sel, bad, ranges = reach_agreement(df, "reach_near")
        if len(sel):
            out += [f"- *Sensitivity, read at the pipe* (chosen after the far-field reading, so not the claim's test): "
                    f"the zero-velocity depth on two normals passing {NEAR_CLEARANCE:g} Rd from the pipe's wall, one "
                    f"either side: {_reach_text(sel, bad, ranges, 'reach_near')}."]
        sel, bad, ranges = reach_agreement(df, "reach_outline")
        if len(sel):
            out += [f"- *Sensitivity, on the outline* (the normals and h on the line of the outline of the flow, not "
                    f"of the half-bulk surface): {_reach_text(sel, bad, ranges, 'reach_outline')}."]
        out.append("")
    return "\n".join(out)


def _outline_cell(r: Any) -> str:
    """The layers page's outline cell of one run: angle, reach on its line, far-span rms [S, bow]."""
    if pd.isna(r.outline_angle):
        return "-"
    mm = 1000.0
    reach = f"{r.reach_outline:.2f}" if pd.notna(r.reach_outline) else "-"
    shape = (f"{r.outline_rms_far * mm:.1f} [{r.outline_s_far * mm:+.1f}, {r.outline_bow_far * mm:+.1f}]"
             if pd.notna(r.outline_rms_far) else "-")
    return f"{r.outline_angle:.1f}, {reach}, {shape}"


def _fmt_err(v: float, e: float) -> str:
    return f"{v:.3g} +- {e:.2g}"


def claims(study: Study) -> list[Claim]:
    """Every claim of the paper's Sections 3.1-3.2, tested on the study's runs."""
    pts = points(study)
    n_runs = int(study.called.shape[0])
    out: list[Claim] = []
    if pts.empty:
        pts = pd.DataFrame(columns=["config", "rpm", "beta", "ratio", "froude", "regime", "uncertain",
                                    "zone1_peak", "zone2_peak", "zone3_extent", "zone1_angle", "zone2_angle"])
    certain = pts[(pts["uncertain"] == False) & pts["regime"].isin(REGIMES)]  # noqa: E712
    pts = pts.assign(pipe=1.0 / pts["ratio"].astype(float))

    # 3.1: beta > 1 gives MU
    hi = certain[certain["beta"] > 1 + 1e-9]
    nonmu = hi[hi["regime"] != "MU"]
    test = "every certain call at beta > 1 is MU (uncertain calls are not counted)"
    if hi.empty:
        v = _cannot(n_runs, "no certain call at beta > 1")
        meas = "no certain call at beta > 1"
    else:
        v = "holds" if nonmu.empty else "does not hold"
        meas = f"{len(hi) - len(nonmu)} of {len(hi)} certain calls at beta > 1 are MU"
        if not nonmu.empty:
            meas += "; not MU: " + ", ".join(f"{r.config} {r.rpm:g} rpm beta {r.beta:g} {r.regime}"
                                              for r in nonmu.itertuples())
    out.append(Claim("mu_above_1", "3.1", "beta > 1 gives Monoflow-up", "Fig. 3", meas, v, test))

    # 3.1: MU without depletion
    mu = certain[certain["regime"] == "MU"]
    test = "zone III extent 0 in every certain MU call"
    if mu.empty:
        out.append(Claim("mu_no_depletion", "3.1", "Monoflow-up has no depletion zone", "Fig. 3, Fig. 9",
                         "no certain MU call", _cannot(n_runs, "no certain MU call"), test))
    else:
        dep = mu[mu["zone3_extent"] > 0]
        meas = f"zone III extent 0 in {len(mu) - len(dep)} of {len(mu)} MU calls" + (
            "; depleted: " + ", ".join(f"{r.config} {r.rpm:g} rpm beta {r.beta:g}: {r.zone3_extent:.0f} deg"
                                       for r in dep.itertuples()) if len(dep) else "")
        out.append(Claim("mu_no_depletion", "3.1", "Monoflow-up has no depletion zone", "Fig. 3, Fig. 9", meas,
                         "holds" if dep.empty else "does not hold", test))

    # 3.1: lowering beta gives BF, then MD
    cols, bad, with_md, with_all, to_lowest = 0, [], 0, 0, 0
    for (config, rpm), col in certain.groupby(["config", "rpm"], sort=True):
        if col["beta"].nunique() < 3:
            continue
        cols += 1
        to_lowest += int(col["beta"].min() <= min(BETAS) + 1e-9)
        ranks = [RANK[r] for r in col.sort_values("beta")["regime"]]
        if any(b < a for a, b in zip(ranks, ranks[1:])):
            bad.append(f"{config} {rpm:g} rpm")
        with_md += int(0 in ranks)
        with_all += int(set(ranks) == {0, 1, 2})
    test = ("in every (pipe, speed) column with 3+ certain calls the regime never rises (MD < BF < MU) as beta "
            "falls, and at least one column reaches MD")
    if cols == 0:
        out.append(Claim("order", "3.1", "lowering beta gives Biflow, then Monoflow-down", "Fig. 3",
                         "no column with 3 certain calls", _cannot(n_runs), test))
    else:
        meas = (f"{cols - len(bad)} of {cols} columns ordered; MD reached in {with_md}, all three regimes in "
                f"{with_all}" + (f"; out of order: {', '.join(bad)}" if bad else ""))
        if bad or with_md:
            verdict = "does not hold" if bad else "holds"
        elif to_lowest:
            verdict = "does not hold"  # run down to the grid's lowest beta and still no MD
        else:  # ordered so far, but no column reaches the low fills where MD would be
            verdict = _cannot(n_runs, f"no column run down to beta {min(BETAS):g}")
        out.append(Claim("order", "3.1", "lowering beta gives Biflow, then Monoflow-down", "Fig. 3", meas,
                         verdict, test))

    # 3.1: bigger pipes reach BF at lower beta (the BF|MU boundary falls with pipe size)
    bnd = boundaries(pts)
    top = bnd[bnd["kind"] == "BF|MU"].sort_values("beta").groupby(["config", "rpm"]).tail(1)
    top = top.assign(pipe=1.0 / top["ratio"].astype(float), bnd=top["beta"], bnd_err=top["sd"])
    desc = "; ".join(_boundary_text(r) for r in top.itertuples())
    no_mu = sorted(f"{c} {r:g} rpm" for (c, r), col in pts.groupby(["config", "rpm"])
                   if "MU" not in set(col["regime"])) if not pts.empty else []
    c = _trend_claim("bf_lower_for_bigger_pipe", "3.1", "bigger pipes reach Biflow at lower beta (the BF/MU "
                     "boundary falls as Rp/Rd grows)", "Fig. 3", top, "pipe", "bnd", ["rpm"], "falls", "Rp/Rd",
                     "; the boundary is the midpoint between the highest BF call and the MU above it (shown +- half "
                     "their step; its standard error step/sqrt(12), uniform in the bracket); two pipes at one "
                     "speed suffice", min_x=2)
    low = bnd[bnd["kind"] == "MD|BF"]
    low_desc = "; ".join(_boundary_text(r) for r in low.itertuples())
    c.measured = (f"BF/MU boundary: {desc or 'none bracketed'}" + (f"; no MU in {', '.join(no_mu)}" if no_mu else "")
                  + f". {c.measured}. (MD/BF boundary, for reference: {low_desc or 'none bracketed'})")
    out.append(c)

    # 3.1: MD comes with a large depletion zone
    md, bf = certain[certain["regime"] == "MD"], certain[certain["regime"] == "BF"]
    test = "zone III extent of certain MD calls minus that of certain BF calls exceeds 2 standard errors"
    if md.empty or bf.empty:
        out.append(Claim("md_depleted", "3.1", "Monoflow-down comes with a large depletion zone (top and back)",
                         "Fig. 3, Fig. 9", f"{len(md)} MD, {len(bf)} BF certain calls",
                         _cannot(n_runs, "needs certain MD and BF calls"), test))
    else:
        dm, db = md["zone3_extent"].astype(float), bf["zone3_extent"].astype(float)
        diff = dm.mean() - db.mean()
        se = math.sqrt((dm.var(ddof=1) if len(dm) > 1 else WIDTH_ERR**2) / len(dm)
                       + (db.var(ddof=1) if len(db) > 1 else WIDTH_ERR**2) / len(db))
        out.append(Claim("md_depleted", "3.1", "Monoflow-down comes with a large depletion zone (top and back)",
                         "Fig. 3, Fig. 9", f"zone III: MD {dm.mean():.0f} deg ({len(dm)}), BF {db.mean():.0f} deg "
                         f"({len(db)}); difference {_fmt_err(diff, SIGMAS * se)} deg",
                         "holds" if diff > SIGMAS * se else "does not hold", test))

    # 3.1: the surface's S, then what the ring fields do not measure (the drum's bulk): said, not guessed
    out += _surface_claims(study.layers, n_runs)
    if study.layers is not None and not study.layers.empty:
        out += _layer_claims(study.layers)
    else:
        out.append(Claim("layer_fr", "3.1", "the flowing layers widen with Fr", "Fig. 2, Appendix A",
                         f"not measured: the flowing layer's depth is read from `collect`'s {LAYER_FILE}, which this "
                         "source lacks (a drumlig analyse summary has it as layer_* columns)",
                         _cannot(n_runs, "not measured"), "none: no quantity of the summary tests it"))
    out.append(_central_claim(study.layers, n_runs))

    # 3.2 zone claims: on Biflow points (the paper's section 3.2 is the Biflow regime)
    bfp = pts[pts["regime"] == "BF"]
    test = "zone-II peak above 2 error bars in every Biflow point"
    moving = bfp.dropna(subset=["zone2_peak"])
    if moving.empty:
        out.append(Claim("z2_moving", "3.2", "in Biflow the grains of zone II still move", "Fig. 4",
                         "no Biflow point", _cannot(n_runs, "no Biflow point"), test))
    else:
        still = moving[moving["zone2_peak"] <= SIGMAS * moving["zone2_peak_err"]]
        out.append(Claim("z2_moving", "3.2", "in Biflow the grains of zone II still move", "Fig. 4",
                         f"zone-II peak {moving['zone2_peak'].min():.3g} to {moving['zone2_peak'].max():.3g} over "
                         f"{len(moving)} Biflow points; at rest in {len(still)}",
                         "holds" if still.empty else "does not hold", test))
    mid = bfp[bfp["beta"].isin([0.0, 0.5, 1.0])]
    out.append(_trend_claim("z1_fr", "3.2.1", "zone-I peak speed shows no clear trend with Fr", "Fig. 6 (left)",
                            mid, "froude", "zone1_peak", ["config", "beta"], "flat", "Fr",
                            "; Biflow points at beta 0, 0.5, 1"))
    out.append(_trend_claim("z2_fr", "3.2.1", "zone-II peak speed rises with Fr", "Fig. 6 (right)",
                            mid, "froude", "zone2_peak", ["config", "beta"], "rises", "Fr",
                            "; Biflow points at beta 0, 0.5, 1"))
    out.append(_trend_claim("widths_fr", "3.2.1", "zone widths do not change with Fr (zone III extent)",
                            "Fig. 5, Fig. 9", mid, "froude", "zone3_extent", ["config", "beta"], "flat", "Fr",
                            f"; error bar of a width {WIDTH_ERR:.1f} deg (18-degree bins)", unit=" deg per unit Fr"))
    out.append(_trend_claim("z1_beta", "3.2.2", "zone-I speed falls as beta drops", "Fig. 7, Fig. 8 (left)",
                            bfp, "beta", "zone1_peak", ["config", "rpm"], "rises", "beta",
                            "; Biflow points (falling as beta drops = rising with beta)"))
    out.append(_trend_claim("z2_beta", "3.2.2", "zone-II speed rises as beta drops", "Fig. 7, Fig. 8 (right)",
                            bfp, "beta", "zone2_peak", ["config", "rpm"], "falls", "beta", "; Biflow points"))
    out.append(_trend_claim("z3_beta", "3.2.2", "zone III widens as beta drops", "Fig. 9",
                            bfp, "beta", "zone3_extent", ["config", "rpm"], "falls", "beta",
                            "; Biflow points", unit=" deg per unit beta"))
    c13 = mid[mid["config"].isin(["C1", "C2", "C3"])]
    out.append(_trend_claim("z1_pipe", "3.2.3", "zone-I speed rises with pipe size", "Fig. 10",
                            c13, "pipe", "zone1_peak", ["rpm", "beta"], "rises", "Rp/Rd",
                            "; Biflow points of C1-C3 at beta 0, 0.5, 1"))
    out.append(_trend_claim("z2_pipe", "3.2.3", "zone-II speed falls with pipe size", "Fig. 10",
                            c13, "pipe", "zone2_peak", ["rpm", "beta"], "falls", "Rp/Rd",
                            "; Biflow points of C1-C3 at beta 0, 0.5, 1"))
    out.append(_trend_claim("widths_pipe", "3.2.3", "zone widths show no specific trend with pipe size",
                            "Fig. 10", c13, "pipe", "zone3_extent", ["rpm", "beta"], "flat", "Rp/Rd",
                            "; Biflow points of C1-C3 at beta 0, 0.5, 1", unit=" deg per unit Rp/Rd"))

    # Fig. 4: the zone angles at Fr 0.05, beta 1, C2 (or the nearest point)
    p4 = fig4_point(pts)
    for key, zone, rng, col in (("z1_angle", "I", (130.0, 150.0), "zone1_angle"),
                                ("z2_angle", "II", (290.0, 330.0), "zone2_angle")):
        test = (f"the peak bin [angle - 9, angle + 9) overlaps {rng[0]:g}-{rng[1]:g} deg at the Fig. 4 point; "
                "all Biflow points listed beside it")
        text = f"zone-{zone} peak near {rng[0]:g}-{rng[1]:g} deg (Fig. 4: Fr 0.05, beta 1, C2)"
        if p4 is None or not np.isfinite(p4[1][col]):
            out.append(Claim(key, "3.2", text, "Fig. 4", "no Biflow point at C2", _cannot(n_runs), test))
            continue
        said, r = p4
        a = float(r[col])
        ok = a + BIN_WIDTH / 2 > rng[0] and a - BIN_WIDTH / 2 < rng[1]
        allv = bfp[col].dropna()
        inside = int(((allv + BIN_WIDTH / 2 > rng[0]) & (allv - BIN_WIDTH / 2 < rng[1])).sum())
        out.append(Claim(key, "3.2", text, "Fig. 4", f"{a:.0f} deg +- 9 at {said}; in range at {inside} of "
                         f"{len(allv)} Biflow points", "holds" if ok else "does not hold", test))

    # Fig. 4: zone I fast and loose, zone II slow and dense (profiles needed for the packing)
    test = "zone-I peak above zone-II peak and zone-I mean packing below zone-II's, both beyond 2 error bars"
    text = "zone I is fast with low packing, zone II slow and denser"
    prof = point_profile(study, p4[1]["runs"].split(",")) if p4 is not None else None
    if prof is None:
        out.append(Claim("z_packing", "3.2", text, "Fig. 4", "no ring profile of the Fig. 4 point",
                         _cannot(n_runs, "no ring profile"), test))
    else:
        z = _zone_packing(prof)
        r = p4[1]
        dv = r["zone1_peak"] - r["zone2_peak"]
        ev = math.hypot(r["zone1_peak_err"], r["zone2_peak_err"])
        dp, ep = z["II"][0] - z["I"][0], math.hypot(z["I"][1], z["II"][1])
        ok = dv > SIGMAS * ev and dp > SIGMAS * ep
        out.append(Claim("z_packing", "3.2", text, "Fig. 4",
                         f"at {p4[0]}: peaks I {_fmt_err(r['zone1_peak'], r['zone1_peak_err'])}, II "
                         f"{_fmt_err(r['zone2_peak'], r['zone2_peak_err'])}; mean packing I {_fmt_err(*z['I'])}, II "
                         f"{_fmt_err(*z['II'])}", "holds" if ok else "does not hold", test))
    return out


def _zone_packing(profile: pd.DataFrame) -> dict[str, tuple[float, float]]:
    from drumlig.analyse.regime import zone_metrics

    zm = zone_metrics(profile)
    out = {}
    for name, bins in (("I", zm.zone1_bins), ("II", zm.zone2_bins)):
        sel = profile[profile["bin"].isin(list(bins))]
        v = sel["packing"].astype(float)
        e = sel["packing_std"].astype(float).fillna(0.0) if "packing_std" in sel else pd.Series(0.0, index=sel.index)
        out[name] = (float(v.mean()) if len(v) else math.nan,
                     float(math.sqrt((e**2).sum()) / len(v)) if len(v) else math.nan)
    return out


def fig4_point(pts: pd.DataFrame, fr: float = 0.05, beta: float = 1.0, config: str = "C2"):
    """(description, row) of the point nearest Fr 0.05, beta 1 at C2 (a Biflow point first)."""
    if pts.empty:
        return None
    cand = pts[(pts["config"] == config) & (pts["regime"] == "BF")]
    if cand.empty:
        return None
    d = np.abs(np.log(cand["froude"].astype(float) / fr)) + np.abs(cand["beta"].astype(float) - beta)
    r = cand.loc[d.idxmin()]
    exact = math.isclose(r["froude"], fr, rel_tol=0.02) and math.isclose(r["beta"], beta)
    said = f"{config}, Fr {r['froude']:.3g}, beta {r['beta']:g}" + ("" if exact else " (nearest Biflow point)")
    return said, r


VERDICTS = ("holds", "does not hold", "cannot tell")


def claims_markdown(study: Study, rows: Sequence[Claim], label: str | None = None) -> str:
    pts = points(study)
    counts = {v: sum(1 for r in rows if r.verdict.startswith(v)) for v in VERDICTS}
    fids = ", ".join(sorted(study.summary["fidelity"].astype(str).unique())) or "none"
    cpu, lost = _cpu_total(study.summary), _unrecorded_total(study.summary)
    lines = [
        "# The paper's claims against drumlig's measurements",
        "",
        "Written by `python bench/paper_study.py claims` (do not edit by hand): every verdict below is "
        "computed from the data by the test in its row.",
        "",
    ] + ([f"**Data: {label}**", ""] if label else []) + [
        f"- Source: `{Path(study.source).name}`; {len(study.summary)} runs, {len(study.called)} with a regime call, "
        f"{len(pts)} points (pipe, speed, beta); fidelity: {fids}"
        + (f"; engine CPU of these runs {cpu:.0f} s" if np.isfinite(cpu) and cpu > 0 else "")
        + (f" (and about {lost:.0f} s unrecorded, in sessions killed with the machine)" if lost > 0 else "") + ".",
        f"- Speeds present: {', '.join(f'{r:g}' for r in sorted(pts['rpm'].unique())) if len(pts) else 'none'} rpm; "
        f"pipes: {', '.join(sorted(pts['config'].unique())) if len(pts) else 'none'}.",
        f"- Verdicts: {counts['holds']} hold, {counts['does not hold']} do not hold, "
        f"{counts['cannot tell']} cannot tell.",
    ]
    lines += [f"- Note: {n}" for n in study.notes]
    lines += ["", "| # | section | the paper's claim | drumlig measured | verdict | figure | test |",
              "|---|---|---|---|---|---|---|"]
    for i, r in enumerate(rows, 1):
        cells = [str(i), r.section, r.text, r.measured, f"**{r.verdict}**", r.figure, r.test]
        lines.append("| " + " | ".join(c.replace("|", "/") for c in cells) + " |")
    lines += ["", "Error bars: the spread between revolutions of a run (zone peaks), the seed spread where a "
              f"point has several seeds (in quadrature), {WIDTH_ERR:.1f} deg for a zone width read from "
              "18-degree bins, half the beta step for a boundary (its standard error step/sqrt(12)). A trend is the common slope of the series "
              f"(fixed intercepts), counted when it exceeds {SIGMAS:g} standard errors.", ""]
    return "\n".join(lines)


# ----------------------------------------------------------------------------------- figures


def _mpl():
    from drumlig.analyse import plots

    return plots


DPI = 200  # of the PNGs


def _save(fig, out: Path, name: str) -> list[Path]:
    """PNG and PDF, each written to a temporary file and renamed (no clipped labels: tight box)."""
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for ext in ("png", "pdf"):
        target = out / f"{name}.{ext}"
        fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=f".{ext}", dir=out)
        os.close(fd)
        try:
            # no creation date in the file: a figure redrawn from the same record is byte-identical
            meta = {"CreationDate": None} if ext == "pdf" else {}
            fig.savefig(tmp, dpi=DPI, bbox_inches="tight", pad_inches=0.05, metadata=meta)
            os.chmod(tmp, 0o644)
            os.replace(tmp, target)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        written.append(target)
    return written


def _cmap(values: Sequence[float], name: str = "viridis"):
    from matplotlib import colormaps

    vals = sorted(set(float(v) for v in values))
    cm = colormaps[name]
    if len(vals) == 1:
        return {vals[0]: cm(0.35)}
    return {v: cm(0.1 + 0.75 * i / (len(vals) - 1)) for i, v in enumerate(vals)}


BETA = r"$\beta$"
RATIO = r"$R_d/R_p$"
SPEED = r"$\langle|v|\rangle/\sqrt{2gR_d}$"
THETA = r"$\theta$ around the pipe (deg; 90 top, 180 back, 270 bottom)"


def _note(ax, lines: Sequence[str]) -> None:
    if lines:
        ax.text(0.01, 0.99, "\n".join(lines), transform=ax.transAxes, va="top", ha="left", fontsize=6.5,
                color="0.35")




@dataclass
class FigureResult:
    name: str
    files: list[Path]
    notes: list[str]
    fig: Any = None


def fig3(study: Study, out: Path, plan: bool = True) -> FigureResult:
    """Bed-behaviour diagram: one panel per Rd/Rp, Fr (log, true values) x beta, regime markers,
    uncertain calls hollow, boundaries between regimes drawn as measured, planned points pending."""
    plots = _mpl()
    from matplotlib.lines import Line2D

    pts = points(study)
    notes: list[str] = []
    fig, axs = plots.new_figure((3.3 * len(CONFIGS), 3.6), ncols=len(CONFIGS), squeeze=False, sharey=True)
    frs = [froude(r) for r in RPMS]
    bnd = boundaries(pts)
    styles = plots.REGIME_STYLE
    for ax, (config, ratio) in zip(axs[0], CONFIGS.items()):
        sub = pts[pts["config"] == config] if not pts.empty else pts
        if plan:
            planned = [(froude(r), b) for r in RPMS for b in BETAS]
            have = {(round(r, 3), round(b, 3)) for r, b in zip(sub.get("rpm", []), sub.get("beta", []))}
            pend = [(froude(r), b) for r in RPMS for b in BETAS if (round(r, 3), round(b, 3)) not in have]
            if pend:
                ax.scatter(*zip(*pend), marker=".", s=12, color="0.7", zorder=1)
                notes.append(f"{config}: {len(pend)} of {len(planned)} stage-1 points pending")
        for regime, st in styles.items():
            sel = sub[sub["regime"] == regime] if not sub.empty else sub
            if sel.empty:
                continue
            sure = sel[~sel["uncertain"].astype(bool)]
            unsure = sel[sel["uncertain"].astype(bool)]
            ax.scatter(sure["froude"], sure["beta"], marker=st["marker"], c=st["color"], s=40, zorder=3)
            ax.scatter(unsure["froude"], unsure["beta"], marker=st["marker"], facecolors="none",
                       edgecolors=st["color"], s=40, lw=1.1, zorder=3)
        if not sub.empty:
            split = sub[sub["regime"] == "split"]
            ax.scatter(split["froude"], split["beta"], marker="x", c="k", s=35, zorder=3)
        b = bnd[bnd["config"] == config] if not bnd.empty else bnd
        for kind, grp in (b.groupby("kind") if not b.empty else []):
            ls = {"BF|MU": "--", "MD|BF": ":"}.get(kind, "-.")
            grp = grp.sort_values("froude")
            # a short bar at each measured boundary and a diamond where s crosses the call's
            # threshold; joined across speeds through the crossing (the sharper estimate) where there is one
            for r in grp.itertuples():
                ax.plot([r.froude / 1.12, r.froude * 1.12], [r.beta, r.beta], color="k", lw=1.4, ls="-")
            ax.scatter(grp["froude"], grp["beta_iso"], marker="D", s=14, facecolors="none", edgecolors="k",
                       lw=0.8, zorder=4)
            if len(grp) > 1:
                # one estimator along the line: the crossings where every speed has one, else the midpoints
                y = grp["beta_iso"] if grp["beta_iso"].notna().all() else grp["beta"]
                ax.plot(grp["froude"], y, color="k", lw=0.9, ls=ls)
        ax.set_xscale("log")
        ax.set_xticks(frs, [f"{f:.3g}" for f in frs], fontsize=7)
        ax.minorticks_off()
        ax.set_xlim(min(frs) / 1.6, max(frs) * 1.6)
        ax.set_title(rf"{config}: $R_d/R_p = {plots.ratio_label(ratio)}$", fontsize=9)
        ax.set_xlabel(r"Froude number Fr $= R_d\omega^2/g$")
        if sub.empty:
            ax.text(0.5, 0.5, "no runs yet", transform=ax.transAxes, ha="center", color="0.5")
    axs[0][0].set_ylabel(r"fill height $\beta = h_0/R_p$")
    handles = [Line2D([], [], ls="", marker=s["marker"], color=s["color"], label=s["label"]) for s in styles.values()]
    handles += [Line2D([], [], ls="", marker="o", mfc="none", mec="k", label="uncertain call (hollow)"),
                Line2D([], [], ls="", marker="x", color="k", label="seeds disagree"),
                Line2D([], [], color="k", lw=1.4, label="boundary (midpoint of two calls)"),
                Line2D([], [], ls="", marker="D", ms=4, mfc="none", mec="k", label="where s crosses the threshold"),
                Line2D([], [], color="k", lw=0.9, ls="--", label="BF/MU boundary"),
                Line2D([], [], color="k", lw=0.9, ls=":", label="MD/BF boundary")]
    if plan:
        handles.append(Line2D([], [], ls="", marker=".", color="0.7", label="planned, pending"))
    fig.legend(handles=handles, loc="outside lower center", ncol=5, fontsize=7, frameon=False)
    return FigureResult("fig3_bed_behaviour", _save(fig, out, "fig3_bed_behaviour"), notes, fig)


def _profile_axes(ax, quantity: str) -> None:
    ax.set_xlim(0, 360)
    ax.set_xticks(range(0, 361, 90))
    ax.set_xlabel(THETA, fontsize=7)
    ax.set_ylabel(SPEED if quantity == "speed_scaled" else "packing fraction")
    ax.set_ylim(bottom=0)


def _profiles_figure(study: Study, out: Path, name: str, panels: Sequence[tuple[str, dict]], vary: str,
                     quantities: Sequence[str], legend: Callable[[float], str], cmap: str = "viridis",
                     title: str = "") -> FigureResult:
    """Rows = quantities, columns = panels (each a selection of points), one curve per value of
    ``vary`` in a sequential colour map; error bars from the revolution (and seed) spread."""
    plots = _mpl()
    pts = points(study)
    notes: list[str] = []
    if study.profiles is None or pts.empty:
        notes.append(f"{name}: not drawn: no ring profiles in the source (pass the runs folder or a collected study)")
        return FigureResult(name, [], notes)
    fig, axs = plots.new_figure((3.6 * len(panels), 2.9 * len(quantities)), nrows=len(quantities),
                                ncols=len(panels), squeeze=False)
    allvals = [v for _, sel in panels for v in _select(pts, sel)[vary]]
    colours = _cmap(allvals or [0.0], cmap)
    keyed: dict[float, Any] = {}  # one legend entry per value of ``vary``, shared by every panel
    drawn = 0
    for j, (ptitle, sel) in enumerate(panels):
        chosen = _select(pts, sel).sort_values(vary)
        missing = sel.get("_missing", [])
        for i, q in enumerate(quantities):
            ax = axs[i][j]
            for r in chosen.itertuples():
                prof = point_profile(study, r.runs.split(","))
                if prof is None:
                    continue
                prof = prof.sort_values("theta_mid")
                line = ax.errorbar(prof["theta_mid"], prof[q], yerr=prof.get(q + "_std"),
                                   color=colours[getattr(r, vary)], marker="o", ms=2.5, lw=1, capsize=1.5)
                keyed.setdefault(float(getattr(r, vary)), line)
                drawn += 1
            _profile_axes(ax, q)
            if i == 0:
                ax.set_title(ptitle, fontsize=8)
            if chosen.empty:
                ax.text(0.5, 0.5, "no run at this point yet", transform=ax.transAxes, ha="center", color="0.5")
        if missing:
            _note(axs[0][j], [f"missing: {', '.join(missing)}"])
            notes.append(f"{name}, {ptitle}: missing {', '.join(missing)}")
    if keyed:
        # outside the panels: inside, a legend of up to seven curves hides the zone-II branch
        order = sorted(keyed)
        fig.legend([keyed[v] for v in order], [legend(v) for v in order], loc="outside right upper",
                   fontsize=7, frameon=False)
    if title:
        fig.suptitle(title, fontsize=9)
    if drawn == 0:
        notes.append(f"{name}: no profile of the chosen points")
    return FigureResult(name, _save(fig, out, name), notes, fig)


def _select(pts: pd.DataFrame, sel: dict) -> pd.DataFrame:
    d = pts
    for k, v in sel.items():
        if k.startswith("_"):
            continue
        if isinstance(v, (list, tuple, set)):
            d = d[d[k].isin(list(v))]
        elif isinstance(v, float):
            d = d[np.isclose(d[k].astype(float), v)]
        else:
            d = d[d[k] == v]
    return d


def _rpm_for(fr: float, pts: pd.DataFrame) -> tuple[float | None, str]:
    """The run speed whose measured Fr is nearest ``fr`` (linear distance), and how it was chosen."""
    if pts.empty:
        return None, f"Fr {fr:g}: no run"
    by = pts.groupby("rpm")["froude"].mean()
    best = min(by.index, key=lambda r: abs(by[r] - fr))
    f = float(by[best])
    return best, (f"Fr {f:.3g}" + ("" if math.isclose(f, fr, rel_tol=0.03) else f" (nearest to the paper's {fr:g})"))


def _missing(pts: pd.DataFrame, want: dict[str, Sequence[Any]], base: dict) -> list[str]:
    """The wanted values of one parameter that have no called point under ``base``, as text."""
    key, values = next(iter(want.items()))
    have_rows = _select(pts, base) if not pts.empty else pts
    if key == "config":
        have = set(have_rows["config"]) if not pts.empty else set()
        return [str(v) for v in values if v not in have]
    have = set(np.round(have_rows[key].astype(float), 3)) if not pts.empty else set()
    fmt = (lambda v: f"Fr {froude(v):.3g}") if key == "rpm" else (lambda v: f"beta {v:g}")
    return [fmt(v) for v in values if round(float(v), 3) not in have]


def fig4(study: Study, out: Path) -> FigureResult:
    """A Biflow profile: speed and packing against theta, zones shaded (Fr 0.05, beta 1, C2 or nearest)."""
    plots = _mpl()
    pts = points(study)
    name = "fig4_biflow_profile"
    p = fig4_point(pts)
    if p is None:
        return FigureResult(name, [], [f"{name}: not drawn: no Biflow point at C2"])
    said, r = p
    prof = point_profile(study, r["runs"].split(","))
    if prof is None:
        return FigureResult(name, [], [f"{name}: not drawn: no ring profile of {said}"])
    from drumlig.analyse.regime import zone_metrics

    fig, ax = plots.new_figure((6.4, 4.0))
    ax = plots.plot_ring_profiles(prof, ax=ax, zones=zone_metrics(prof))
    ax.set_xlabel(THETA)
    ax.set_ylabel(SPEED, color="tab:blue")
    tex = said.replace("beta", r"$\beta$").replace("C2,", rf"C2 ($R_d/R_p$ = {plots.ratio_label(r['ratio'])}),")
    ax.set_title(f"{tex}; zone I peak {r['zone1_angle']:.0f} deg, zone II peak {r['zone2_angle']:.0f} deg",
                 fontsize=8, pad=22)
    return FigureResult(name, _save(fig, out, name), [f"{name}: {said}"], fig)


def _froude_legend(fr: float) -> str:
    return f"Fr {fr:.3g}"


def fig5(study: Study, out: Path, config: str = "C2") -> FigureResult:
    """Speed profiles for the four Froude numbers at beta 1, 0.5, 0."""
    pts = points(study)
    panels = []
    for b in (1.0, 0.5, 0.0):
        base = {"config": config, "beta": b}
        panels.append((rf"{config}, $\beta$ = {b:g}", {**base, "_missing": _missing(pts, {"rpm": RPMS}, base)}))
    return _profiles_figure(study, out, "fig5_speed_vs_fr", panels, "froude", ["speed_scaled"], _froude_legend,
                            cmap="viridis")


def _trend_figure(study: Study, out: Path, name: str, x: str, hue: str, sel: dict, xlabel: str,
                  hue_legend: Callable[[float], str], logx: bool = False, panels_by: str | None = None,
                  panel_values: Sequence[Any] = (None,), panel_title: Callable[[Any], str] = str,
                  title: str = "") -> FigureResult:
    plots = _mpl()
    pts = points(study)
    notes: list[str] = []
    fig, axs = plots.new_figure((3.6 * 2, 2.9 * len(panel_values)), nrows=len(panel_values), ncols=2, squeeze=False)
    for i, pv in enumerate(panel_values):
        base = dict(sel)
        if panels_by is not None:
            base[panels_by] = pv
        d = _select(pts, base) if not pts.empty else pts
        d = d[d["regime"] == "BF"] if not d.empty else d
        colours = _cmap(sorted(set(d[hue])) if not d.empty else [0.0])
        for j, (y, zname) in enumerate((("zone1_peak", "I"), ("zone2_peak", "II"))):
            ax = axs[i][j]
            for hv, grp in (d.groupby(hue, sort=True) if not d.empty else []):
                grp = grp.sort_values(x)
                ax.errorbar(grp[x], grp[y], yerr=grp[y + "_err"], color=colours[hv], marker="o", ms=3.5,
                            capsize=2, lw=1, label=hue_legend(hv))
            if logx:
                ax.set_xscale("log")
                frs = [froude(r) for r in RPMS]
                ax.set_xticks(frs, [f"{f:.3g}" for f in frs], fontsize=7)
                ax.minorticks_off()
            ax.set_xlabel(xlabel)
            ax.set_ylabel(rf"zone {zname} peak {SPEED}")
            t = f"zone {zname}" + (f", {panel_title(pv)}" if panels_by is not None else "")
            ax.set_title(t, fontsize=8)
            if d.empty:
                ax.text(0.5, 0.5, "no Biflow run here yet", transform=ax.transAxes, ha="center", color="0.5")
            else:
                ax.legend(fontsize=6.5)
        if not d.empty:
            lacking = [hue_legend(h) for h, g in d.groupby(hue) if g[x].nunique() < 2]
            if lacking:
                _note(axs[i][0], [f"one point only: {', '.join(lacking)}"])
                notes.append(f"{name}{', ' + panel_title(pv) if panels_by else ''}: one point only for "
                             f"{', '.join(lacking)}")
    notes.append(f"{name}: Biflow points only (the paper's section 3.2)")
    if title:
        fig.suptitle(title, fontsize=8)
    return FigureResult(name, _save(fig, out, name), notes, fig)


def fig6(study: Study, out: Path, config: str = "C2") -> FigureResult:
    """Zone-I and zone-II peak speeds against Fr (one line per beta)."""
    return _trend_figure(study, out, "fig6_peaks_vs_fr", "froude", "beta", {"config": config},
                         r"Froude number Fr $= R_d\omega^2/g$", lambda b: rf"$\beta$ = {b:g}", logx=True,
                         panels_by=None)


PAPER_FR_FIG7 = (0.022, 0.134, 0.274)


def _three_speeds(pts: pd.DataFrame) -> list[tuple[float, str]]:
    chosen, seen = [], set()
    for fr in PAPER_FR_FIG7:
        rpm, said = _rpm_for(fr, pts)
        if rpm is not None and rpm not in seen:
            chosen.append((rpm, said))
            seen.add(rpm)
    return chosen


def fig7(study: Study, out: Path, config: str = "C2", quantity: str = "speed_scaled",
         name: str = "fig7_speed_vs_beta") -> FigureResult:
    """Speed (Fig. 7) or packing (Fig. 9) profiles for several beta at three Froude numbers."""
    pts = points(study)
    panels = []
    for rpm, said in _three_speeds(pts):
        base = {"config": config, "rpm": rpm}
        panels.append((f"{config}, {said}", {**base, "_missing": _missing(pts, {"beta": BETAS}, base)}))
    if not panels:
        return FigureResult(name, [], [f"{name}: not drawn: no run"])
    return _profiles_figure(study, out, name, panels, "beta", [quantity], lambda b: rf"$\beta$ = {b:g}",
                            cmap="cividis")


def fig8(study: Study, out: Path, config: str = "C2") -> FigureResult:
    """Zone-I and zone-II peak speeds against beta, one line per Froude number (the three of Fig. 7)."""
    pts = points(study)
    speeds = _three_speeds(pts)
    title = f"{config}; " + "; ".join(said for _, said in speeds) if speeds else f"{config}: no run"
    return _trend_figure(study, out, "fig8_peaks_vs_beta", "beta", "froude",
                         {"config": config, "rpm": [s[0] for s in speeds]}, r"fill height $\beta = h_0/R_p$",
                         _froude_legend, title=title)


def fig9(study: Study, out: Path, config: str = "C2") -> FigureResult:
    return fig7(study, out, config, "packing", "fig9_packing_vs_beta")


def fig10(study: Study, out: Path) -> FigureResult:
    """Speed profiles for C1, C2, C3 at beta 1, 0.5, 0 and Fr about 0.14 (the nearest grid speed)."""
    pts = points(study)
    rpm, said = _rpm_for(0.14, pts)
    name = "fig10_speed_vs_pipe"
    if rpm is None:
        return FigureResult(name, [], [f"{name}: not drawn: no run"])
    panels = []
    for b in (1.0, 0.5, 0.0):
        base = {"rpm": rpm, "beta": b}
        sel = {**base, "config": ["C1", "C2", "C3"],
               "_missing": _missing(pts, {"config": ["C1", "C2", "C3"]}, base)}
        panels.append((rf"$\beta$ = {b:g}, {said}", sel))
    plots = _mpl()
    return _profiles_figure(study, out, name, panels, "ratio", ["speed_scaled"],
                            lambda r: rf"$R_d/R_p$ = {plots.ratio_label(r)}", cmap="plasma")


FIGURES: dict[str, Callable[..., FigureResult]] = {
    "fig3": fig3, "fig4": fig4, "fig5": fig5, "fig6": fig6, "fig7": fig7, "fig8": fig8, "fig9": fig9, "fig10": fig10,
}


def fig_layer(sources: Sequence[tuple[str, Study]], out: Path) -> FigureResult:
    """The pipe's bottom depth against the depth of the downhill flow, per run with a section map,
    read far from the pipe (the claim's reading) and, in a second panel, at the pipe (the
    sensitivity, :data:`NEAR_CLEARANCE`): regime as marker (hollow: uncertain), the campaign
    filled by pipe, the cause runs grey; the line where the two depths meet (reach 1) and the
    fitted surface (pipe bottom at 0)."""
    plots = _mpl()
    from matplotlib.lines import Line2D

    fig, axes = plots.new_figure((8.4, 4.0), ncols=2, sharex=True, sharey=True)
    mm = 1000.0
    notes: list[str] = []
    colours = _cmap(CONFIGS.values(), "plasma")
    top = 0.0
    offsets = sorted({abs(o) for o in LAYER_OFFSETS})
    readings = (("zero_depth", f"far from the pipe: normals at ±{' and ±'.join(f'{o:g}' for o in offsets)} m"),
                ("zero_depth_near", f"at the pipe: normals {NEAR_CLEARANCE:g} $R_d$ from its wall"))
    for i, (name, study) in enumerate(sources):
        df = study.layers
        if df is None or df.empty:
            notes.append(f"{name}: no section map")
            continue
        cause = i > 0  # the first source is the campaign, the others cause runs
        for ax, (column, _title) in zip(axes, readings):
            if column not in df:
                continue
            for r in df.itertuples():
                st = plots.REGIME_STYLE.get(r.regime)
                depth = getattr(r, column)
                if st is None or not np.isfinite(depth):
                    continue
                colour = "0.55" if cause else colours[float(r.ratio)]
                face = "none" if r.uncertain is not False else colour
                ax.scatter(r.pipe_bottom_depth * mm, depth * mm, marker=st["marker"], s=30, facecolors=face,
                           edgecolors=colour, lw=1.0, zorder=3)
                top = max(top, r.pipe_bottom_depth * mm, depth * mm)
    top = 10 * math.ceil(top / 10 + 0.5)
    for ax, (_column, title) in zip(axes, readings):
        ax.plot([0, top], [0, top], color="k", lw=0.9, ls="--")
        ax.axvline(0.0, color="k", lw=0.7, ls=":")
        ax.set_title(title, fontsize="small")
        ax.set_xlabel(r"pipe's bottom below the fitted surface, $h + R_p$ (mm)")
    axes[0].set_xlim(min(-20.0, axes[0].get_xlim()[0]), top)
    axes[0].set_ylim(0, top)
    axes[0].set_ylabel("depth where the flow turns uphill (lab frame, mm)")
    handles = [Line2D([], [], ls="", marker=st["marker"], color="k", label=st["label"])
               for st in plots.REGIME_STYLE.values()]
    campaign = sources[0][1].layers if sources else None
    handles += [Line2D([], [], ls="", marker="o", color=colours[r], label=rf"campaign, $R_d/R_p$ = {plots.ratio_label(r)}")
                for r in sorted(colours) if campaign is not None and (campaign["ratio"] == r).any()]
    if len(sources) > 1:
        handles.append(Line2D([], [], ls="", marker="o", color="0.55", label="cause runs (C2, 20 rpm)"))
    handles += [Line2D([], [], ls="", marker="o", mfc="none", mec="k", label="uncertain call (hollow)"),
                Line2D([], [], color="k", lw=0.9, ls="--", label="the two depths equal (reach 1)"),
                Line2D([], [], color="k", lw=0.7, ls=":", label="pipe's bottom at the surface")]
    axes[0].legend(handles=handles, fontsize=6.5, frameon=False, loc="upper left")
    return FigureResult("flowing_layer", _save(fig, out, "flowing_layer"), notes, fig)


# ----------------------------------------------------------------------------------- causes

#: Why a boundary may sit elsewhere than in the paper: each cause is one change to the campaign's
#: scene, run on the columns where the paper's boundaries lie. The baseline is the campaign itself.
CAUSES: dict[str, tuple[str, dict[str, dict[str, Any]]]] = {
    "slab": ("a periodic slab 5 bead diameters thick (the draft's) instead of the full drum with end plates",
             {"geometry": {"ends": "periodic", "drum_length": 0.04}}),
    "minangle": ("friction mixing rule: Yade's min angle instead of the mean", {"numerics": {"mixing_rule": "min_angle"}}),
    "wall05": ("wall friction 0.5 instead of the paper's 0.8 (particle-wall contact 0.60 instead of 0.75 by the "
               "mean rule)", {"wall": {"friction": 0.5}}),
    "wall08": ("particle-wall contact friction 0.80, the paper's wall value taken as the contact's, instead of "
               "the mean 0.75 (wall material 0.9 under the mean rule)", {"wall": {"friction": 0.9}}),
    "length": ("half the paper's drum length (0.08 m, end plates) instead of 0.16 m", {"geometry": {"drum_length": 0.08}}),
    "rolling01": ("rolling resistance 0.1 (the draft's) instead of none (the paper's)",
                  {"numerics": {"rolling_friction": 0.1}}),
    "fricangle": ("the paper's friction values read as Yade friction angles in radians (Yade's FrictMat.frictionAngle "
                  "is one): contact coefficients tan 0.7 = 0.842 for glass and tan 0.8 = 1.030 for the wall, instead of "
                  "0.7 and 0.8", {"particles": {"material": {"friction": 0.8423}}, "wall": {"friction": 1.0296}}),
    "stillh0": ("h0 read as the height of the still poured bed (the paper's 'initial height of the packing'): "
                "the bead count at its bulk packing 0.59 instead of the turning bed's 0.55 (fill.bed_packing), "
                "1.2-3 bead diameters higher at equal beta (1.6 at C2 beta 1); fills whose turning bed would "
                "crowd the drum left out", {"fill": {"bed_packing": 0.59}}),
    "fr": ("the Froude numbers the paper's Figs. 7-9 quote (0.134, 0.274) instead of the grid's", {}),
}
CAUSE_CONFIGS = ("C1", "C2")
CAUSE_RPM = 20.0
CAUSE_BETAS = BETAS + EXTENSION_BETAS


def cause_points() -> list[dict[str, Any]]:
    tables = []
    for cause, (_, change) in CAUSES.items():
        for config in CAUSE_CONFIGS:
            speeds = [("fr", {"froude": f}) for f in (0.134, 0.274)] if cause == "fr" else [("rpm", {"rpm": CAUSE_RPM})]
            for tag, motion in speeds:
                for b in CAUSE_BETAS:
                    if not fits(config, b) or not _turning_bed_fits(config, b, change):
                        continue
                    t = {"name": f"cause-{cause}_{config}_{tag}{_tag(next(iter(motion.values())))}_b{b:.2f}",
                         "geometry": {"config": config}, "motion": dict(motion), "fill": {"beta": b}}
                    for s, v in change.items():
                        t.setdefault(s, {}).update(v)
                    tables.append(t)
    return tables


#: The largest share of the pipe-drum annulus a cause's bed may need when it turns, at the
#: turning packing 0.55 (docs/deck.md): a fuller drum has no free surface to call a regime on.
MAX_TURNING_FILL = 0.97
#: The packing a bed turns at: drumlig's own count trim packing (docs/deck.md).
TURNING_PACKING = Fill().bed_packing


def _turning_bed_fits(config: str, beta: float, change: dict[str, dict[str, Any]]) -> bool:
    """Whether a cause that counts its beads at another ``fill.bed_packing`` leaves the turning bed
    room for a surface: its area at the turning packing within :data:`MAX_TURNING_FILL` of the
    annulus. Causes that keep the count's packing always fit where the campaign's point does."""
    packing = change.get("fill", {}).get("bed_packing")
    if packing is None:
        return True
    rp = DRUM_RADIUS / CONFIGS[config]
    annulus = bed_area(DRUM_RADIUS, rp, DRUM_RADIUS)
    return packing / TURNING_PACKING * bed_area(DRUM_RADIUS, rp, beta * rp) <= MAX_TURNING_FILL * annulus


def cause_shifts(cause_study: Study, baseline: Study) -> pd.DataFrame:
    """Boundary shift per cause: each cause's boundaries minus the baseline's in the same column
    (for 'fr', against the baseline column of the nearest grid speed), with both error bars."""
    base_b = boundaries(points(baseline))
    rows = []
    s = cause_study.summary
    s = s.assign(cause=s["run"].astype(str).str.extract(r"^cause-([a-z0-9]+)_", expand=False))
    for cause, grp in s.groupby("cause"):
        sub = Study(grp.drop(columns=["cause"]).reset_index(drop=True), None, cause_study.source)
        b = boundaries(points(sub))
        for r in b.itertuples():
            rpm = r.rpm if cause != "fr" else min(RPMS, key=lambda x: abs(froude(x) - r.froude))
            ref = base_b[(base_b["config"] == r.config) & np.isclose(base_b["rpm"], rpm) & (base_b["kind"] == r.kind)]
            shift = r.beta - ref["beta"].iloc[0] if not ref.empty else math.nan
            err = math.hypot(r.err, ref["err"].iloc[0]) if not ref.empty else math.nan
            base_iso = ref["beta_iso"].iloc[0] if not ref.empty else math.nan
            rows.append({"cause": cause, "what": CAUSES.get(cause, ("?", {}))[0], "config": r.config,
                         "froude": r.froude, "boundary": r.kind, "beta": r.beta, "beta_err": r.err,
                         "baseline_beta": ref["beta"].iloc[0] if not ref.empty else math.nan,
                         "shift": shift, "shift_err": err, "beta_iso": r.beta_iso, "baseline_beta_iso": base_iso,
                         "iso_shift": r.beta_iso - base_iso,
                         "verdict": ("no baseline boundary" if ref.empty else
                                     "shifts" if abs(shift) > err + 1e-12 else "within the step")})
    return pd.DataFrame(rows, columns=["cause", "what", "config", "froude", "boundary", "beta", "beta_err",
                                       "baseline_beta", "shift", "shift_err", "beta_iso", "baseline_beta_iso",
                                       "iso_shift", "verdict"])


def _share_column(df: pd.DataFrame) -> pd.DataFrame:
    """The called rows with their under share and its revolution spread as numbers."""
    out = df[df["has_call"]].copy()
    for c in ("under_share", "under_share_rev_std"):
        out[c] = pd.to_numeric(out[c], errors="coerce") if c in out.columns else math.nan
    return out


def share_slope(column: pd.DataFrame, beta: float) -> tuple[float, float, int, float, float]:
    """Local slope ``ds/dbeta`` of the under share at ``beta`` in one (pipe, speed) column of
    points (:func:`_share_points`: one row per beta): a line through the point and its nearest
    neighbour in beta on each side (one grid step either side, 0.5 in stage 1 and 1 in stage 2,
    because s(beta) is far from straight: steep below beta 0, flat above, steep again past 2),
    weighted by the points' errors, with its standard error from them.
    Returns ``(slope, se, n_betas, beta_lo, beta_hi)``, the last two the fitted span;
    ``(nan, nan, n, nan, nan)`` with fewer than two betas."""
    col = column.dropna(subset=["under_share"]).sort_values("beta")
    b = col["beta"].to_numpy(float)
    here = np.isclose(b, beta)
    if not here.any():  # no point to take the slope at: a secant of its neighbours would pass for one
        return math.nan, math.nan, 0, math.nan, math.nan
    below, above = b[(b < beta) & ~here], b[(b > beta) & ~here]
    keep = here | np.isin(b, [below.max()] if below.size else []) | np.isin(b, [above.min()] if above.size else [])
    col = col[keep]
    n = len(col)
    if n < 2:
        return math.nan, math.nan, n, math.nan, math.nan
    k, se = weighted_slope(*(col[c].to_numpy(float) for c in ("beta", "under_share", "under_share_err")))
    return k, se, n, float(col["beta"].min()), float(col["beta"].max())


def weighted_slope(x: np.ndarray, y: np.ndarray, sd: np.ndarray) -> tuple[float, float]:
    """Slope of the least-squares line through ``(x, y)`` (shape ``(n,)``, ``n >= 2``) weighted
    by the errors ``sd``, and its standard error from those errors (not from the scatter: with
    two to four points the scatter is no estimate); the error is NaN where an error is zero or
    missing, so no verdict is drawn from it."""
    if len(x) == 2:
        k, se = (y[1] - y[0]) / (x[1] - x[0]), math.hypot(sd[0], sd[1]) / abs(x[1] - x[0])
    elif np.all(np.isfinite(sd) & (sd > 0)):
        (k, _), cov = np.polyfit(x, y, 1, w=1.0 / sd, cov="unscaled")
        se = math.sqrt(cov[0, 0])
    else:  # an error of zero or none: the line stands, its error does not
        k, se = np.polyfit(x, y, 1)[0], math.nan
    return float(k), float(se) if se > 0 else math.nan


def pooled_spread(spreads: pd.Series) -> float:
    """The root-mean-square of per-run revolution spreads (their pooled standard deviation when
    every run has the same number of revolutions); 0 without any."""
    v = pd.to_numeric(spreads, errors="coerce").to_numpy(float)
    v = v[np.isfinite(v)]
    return float(np.sqrt(np.mean(v**2))) if v.size else 0.0


def share_floor(*studies: Study) -> float:
    """The floor of a run's revolution spread in the cause tables: the spread pooled over every
    called run of ``studies`` (a two-revolution run's own spread is a one-degree-of-freedom
    estimate and can come out near zero by chance)."""
    return pooled_spread(pd.concat([_share_column(s.summary)["under_share_rev_std"] for s in studies]))


def _share_points(runs: pd.DataFrame, keys: list[str], floor: float) -> pd.DataFrame:
    """One row per point (``keys``): the under share averaged over its seeds, and its error, the
    revolution spreads (each at least ``floor``) and the seed spread in quadrature, as
    :func:`points` does for the zone peaks; ``regime`` is 'split' where seeds disagree."""
    rows = []
    for key, grp in runs.groupby(keys, sort=True):
        rev = np.fmax(grp["under_share_rev_std"].astype(float).fillna(floor), floor)
        share, err = seed_mean(grp["under_share"].astype(float), rev)
        regimes = set(grp["regime"])
        repose = pd.to_numeric(grp.get("angle_of_repose", pd.Series(math.nan, index=grp.index)), errors="coerce")
        rows.append(dict(zip(keys, key)) | {
            "under_share": share, "under_share_err": err, "n_seeds": len(grp),
            "regime": regimes.pop() if len(regimes) == 1 else "split",
            "repose": float(repose.mean()) if repose.notna().any() else math.nan})
    return pd.DataFrame(rows, columns=keys + ["under_share", "under_share_err", "n_seeds", "regime", "repose"])


def cause_share_shifts(cause_study: Study, baseline: Study, s_low: float = S_LOW, s_high: float = S_HIGH) -> pd.DataFrame:
    """What each cause does to the flux balance where the map's boundary is not bracketed.

    The regime call is a threshold on the under share ``s`` (MU below ``s_low``, MD above
    ``s_high``; ``drumlig.analyse.regime.RegimeOptions``), so a cause moves a boundary by moving
    ``s``. Per cause point (its seeds averaged, :func:`_share_points`): ``ds`` = its ``s`` minus
    the baseline's at the same (pipe, speed, beta), the two errors in quadrature; and the shift
    of the iso-share lines in beta, ``-ds / k``, where ``k = ds/dbeta`` is the baseline column's
    local slope (:func:`share_slope`). Where the boundary lies beyond the grid (no call changes),
    that is the boundary's shift to first order in ``ds``; ``beta_to_mu``/``beta_to_md`` say how
    far (at slope ``k``) the baseline lies from each threshold, so a reader can see whether a
    cause is of the size the gap to the paper needs. Where ``k`` is within two standard errors
    of zero, s is flat in beta and gives no scale: the shift and the distances are NaN, and
    ``ds`` alone is the measurement.
    """
    cs, bs = _share_column(cause_study.summary), _share_column(baseline.summary)
    pooled = share_floor(cause_study, baseline)  # each run's spread is floored at it
    cs = cs.assign(cause=cs["run"].astype(str).str.extract(r"^cause-([a-z0-9]+)_", expand=False))
    cpts = _share_points(cs, ["cause", "config", "rpm", "beta"], pooled)
    bpts = _share_points(bs, ["config", "rpm", "beta"], pooled)
    rows = []
    for r in cpts.itertuples():
        col = bpts[(bpts["config"] == r.config) & np.isclose(bpts["rpm"], r.rpm)]
        ref = col[np.isclose(col["beta"], r.beta)]
        row = {"cause": r.cause, "config": r.config, "rpm": r.rpm, "beta": r.beta, "regime": r.regime,
               "n_seeds": r.n_seeds, "baseline_regime": ref["regime"].iloc[0] if not ref.empty else None,
               "s": r.under_share, "s_err": r.under_share_err, "repose": r.repose}
        if ref.empty:
            rows.append(row | {"verdict": "no baseline run at this point"})
            continue
        k, k_se, n, lo, hi = share_slope(col, r.beta)
        s0, e0 = float(ref["under_share"].iloc[0]), float(ref["under_share_err"].iloc[0])
        ds, ds_err = r.under_share - s0, math.hypot(r.under_share_err, e0)
        # a slope within two standard errors of zero gives no scale: s is flat in beta there
        steep = np.isfinite(k) and abs(k) > SIGMAS * k_se
        shift = -ds / k if steep else math.nan
        shift_err = math.hypot(ds_err / k, ds * k_se / k**2) if steep else math.nan
        row |= {"baseline_n_seeds": int(ref["n_seeds"].iloc[0]), "baseline_s": s0, "baseline_s_err": e0,
                "baseline_repose": float(ref["repose"].iloc[0]),
                "ds": ds, "ds_err": ds_err, "slope": k, "slope_err": k_se,
                "slope_n": n, "slope_lo": lo, "slope_hi": hi, "beta_shift": shift, "beta_shift_err": shift_err,
                "beta_to_mu": (s_low - s0) / k if steep else math.nan,
                "beta_to_md": (s_high - s0) / k if steep else math.nan,
                "verdict": ("changes the call" if r.regime != row["baseline_regime"] else
                            "moves s" if abs(ds) > SIGMAS * ds_err else "within the noise")}
        rows.append(row)
    cols = ["cause", "config", "rpm", "beta", "regime", "n_seeds", "baseline_regime", "baseline_n_seeds", "s",
            "s_err", "baseline_s", "baseline_s_err", "repose", "baseline_repose", "ds", "ds_err", "slope", "slope_err", "slope_n",
            "slope_lo", "slope_hi", "beta_shift",
            "beta_shift_err", "beta_to_mu", "beta_to_md", "verdict"]
    return pd.DataFrame(rows, columns=cols).sort_values(["cause", "config", "rpm", "beta"], ignore_index=True)


def froude_effect(baseline: Study, s_low: float = S_LOW, floor: float | None = None) -> pd.DataFrame:
    """The Froude number as a cause, read off the campaign's own columns rather than run apart.

    Per (pipe, beta) run at two or more speeds: the under share at the slowest and the fastest
    speed (seeds averaged, errors as in :func:`cause_share_shifts`, each run's spread floored at
    ``floor``: by default the spread pooled over the baseline's runs; the cause page passes the
    one :func:`cause_share_shifts` uses, so a point has one error on it), the slope ``ds/dFr`` of a line through every speed
    weighted by those errors (:func:`weighted_slope`), and the lowest ``s`` over the speeds with
    how far it lies above the MU threshold ``s_low``. The grid's Froude numbers (0.0224-0.357)
    bracket the 0.134 and 0.274 that the paper's Figs. 7-9 quote, so this replaces runs there.
    """
    bs = _share_column(baseline.summary)
    floor = pooled_spread(bs["under_share_rev_std"]) if floor is None else floor
    pts = _share_points(bs, ["config", "beta", "rpm"], floor)
    rows = []
    for (config, beta), col in pts.groupby(["config", "beta"], sort=True):
        col = col.dropna(subset=["under_share"]).sort_values("rpm")
        if len(col) < 2:
            continue
        fr = np.array([froude(r) for r in col["rpm"]])
        k, se = weighted_slope(fr, col["under_share"].to_numpy(float), col["under_share_err"].to_numpy(float))
        low = col.loc[col["under_share"].idxmin()]
        moves = bool(np.isfinite(se) and abs(k) > SIGMAS * se)
        rows.append({"config": config, "beta": beta, "n_speeds": len(col), "fr_min": fr[0], "fr_max": fr[-1],
                     "s_first": col["under_share"].iloc[0], "s_first_err": col["under_share_err"].iloc[0],
                     "s_last": col["under_share"].iloc[-1], "s_last_err": col["under_share_err"].iloc[-1],
                     "slope": k, "slope_err": se, "s_min": low["under_share"], "s_min_rpm": low["rpm"],
                     "gap_to_mu": low["under_share"] - s_low,
                     "regimes": "/".join(sorted(set(col["regime"]))),
                     "moves": moves,
                     "verdict": ("n/a (no error)" if not np.isfinite(se) else
                                 "within the noise" if not moves else
                                 "s falls as Fr rises" if k < 0 else "s rises as Fr rises")})
    return pd.DataFrame(rows, columns=["config", "beta", "n_speeds", "fr_min", "fr_max", "s_first", "s_first_err",
                                       "s_last", "s_last_err", "slope", "slope_err", "s_min", "s_min_rpm",
                                       "gap_to_mu", "regimes", "moves", "verdict"])


#: The under shares at which :func:`threshold_effect` reads a column's fall to Monoflow-up: the
#: rule's own (0.1) and three looser ones a by-eye call might use.
MU_LEVELS = (0.1, 0.2, 0.3, 0.4)
#: The fills where the paper has Monoflow-up ("beta > 1") that the grid runs.
PAPER_MU_BETAS = (1.5, 2.0)


def threshold_effect(baseline: Study, levels: Sequence[float] = MU_LEVELS) -> pd.DataFrame:
    """The classifier's Monoflow-up threshold as a cause, read off the campaign's columns: per
    (pipe, speed) column whose under share falls below any of ``levels``, the beta where s first
    falls through each level as beta rises (on a straight line between the two betas either side;
    seeds averaged; -inf where the column's lowest beta is already below it, NaN where it never
    gets below), and s at the paper's Monoflow-up fills. Not a change to the rule: how far a looser
    Monoflow-up call would move the boundary."""
    bs = _share_column(baseline.summary)
    if bs.empty:
        return pd.DataFrame()
    pts = _share_points(bs, ["config", "rpm", "beta"], pooled_spread(bs["under_share_rev_std"]))
    rows = []
    for (config, rpm), col in pts.groupby(["config", "rpm"], sort=True):
        col = col.dropna(subset=["under_share"]).sort_values("beta")
        b, sh = col["beta"].to_numpy(float), col["under_share"].to_numpy(float)
        crossings = {level: _first_fall(b, sh, level) for level in levels}
        if all(np.isnan(v) for v in crossings.values()):
            continue
        at = {pb: (float(sh[np.isclose(b, pb)][0]) if np.isclose(b, pb).any() else math.nan) for pb in PAPER_MU_BETAS}
        rows.append({"config": config, "rpm": rpm, "betas": len(b), "beta_min": b[0], "beta_max": b[-1],
                     **{f"beta_at_{level:g}": v for level, v in crossings.items()},
                     **{f"s_at_{pb:g}": v for pb, v in at.items()}})
    return pd.DataFrame(rows)


def _first_fall(beta: np.ndarray, share: np.ndarray, level: float) -> float:
    """The beta where ``share`` (ordered by ``beta``) first falls through ``level`` as beta rises,
    on the line between the two betas either side; -inf where the lowest beta is already below
    ``level`` (the fall lies below the betas run), NaN where share never gets below it."""
    if share.size and share[0] < level:
        return -math.inf
    for i in range(len(beta) - 1):
        if share[i] >= level > share[i + 1]:
            return float(beta[i] + (share[i] - level) / (share[i] - share[i + 1]) * (beta[i + 1] - beta[i]))
    return math.nan


def _crossing_cell(beta: float, lowest: float, highest: float) -> str:
    if np.isnan(beta):
        return f"> {highest:g} (not reached)"
    return f"< {lowest:g}" if np.isinf(beta) else f"{beta:.2f}"


def _columns_named(columns: pd.DataFrame) -> str:
    return ", ".join(f"{d['config']} {d['rpm']:g} rpm" for _, d in columns.iterrows())


def threshold_markdown(effect: pd.DataFrame, levels: Sequence[float] = MU_LEVELS) -> list[str]:
    """The threshold section of the cause table (lines of Markdown; none without a column)."""
    if effect.empty:
        return []
    head = " | ".join(f"s falls through {level:g} at β" for level in levels)
    out = ["## The classifier's Monoflow-up threshold, from the campaign's columns", "",
           f"drumlig calls Monoflow-up where the under share s is below {levels[0]:g}; the paper called it by eye. Not a",
           f"change to the rule: in each column where s gets below {levels[-1]:g}, the beta where s first falls through",
           "each threshold (on the line between the betas either side, seeds averaged; '<' where it is below at",
           "the column's lowest beta run, '>' where it never gets below), and s at the fills where the",
           "paper has Monoflow-up. A by-eye call that put the boundary at the paper's beta > 1 would have to call",
           "Monoflow-up a flow with that share of it passing under the pipe.", "",
           f"| pipe | rpm | betas | {head} | "
           + " | ".join(f"s at β {pb:g}" for pb in PAPER_MU_BETAS) + " |",
           "|---|---|---|" + "---|" * (len(levels) + len(PAPER_MU_BETAS))]
    for _, d in effect.iterrows():  # the columns' names hold dots: no itertuples
        cells = [_crossing_cell(d[f"beta_at_{level:g}"], d["beta_min"], d["beta_max"]) for level in levels]
        cells += [("-" if not np.isfinite(d[f"s_at_{pb:g}"]) else f"{d[f's_at_{pb:g}']:.3f}") for pb in PAPER_MU_BETAS]
        out.append(f"| {d['config']} | {d['rpm']:g} | {int(d['betas'])} | " + " | ".join(cells) + " |")
    first = effect[f"s_at_{PAPER_MU_BETAS[0]:g}"]
    loose = effect[first >= levels[-1]]
    out += [""]
    if first.notna().any():
        out.append(f"At β {PAPER_MU_BETAS[0]:g}, the lowest fill where the paper has Monoflow-up, s is "
                   f"{first.min():.3f} to {first.max():.3f}. "
                   + (f"In {len(loose)} of {len(effect)} columns ({_columns_named(loose)}) it is {levels[-1]:g} or more "
                      f"({loose[first.name].min():.3f}-{loose[first.name].max():.3f}): a Monoflow-up call there "
                      f"would call a flow with that share of it under the pipe 'over the pipe only', so no threshold "
                      "explains the paper's boundary in them. " if len(loose) else "")
                   + "".join(f"Below {level:g} at β {PAPER_MU_BETAS[0]:g}: {_columns_named(sub)}. "
                             for level, sub in ((lv, effect[(first < lv) & (first >= lo)])
                                                for lo, lv in zip((0.0,) + tuple(levels[:-1]), levels))
                             if level != levels[0] and len(sub))
                   + (f"Below {levels[0]:g} (the rule's own Monoflow-up) at β {PAPER_MU_BETAS[0]:g}: "
                      f"{_columns_named(effect[first < levels[0]])}." if (first < levels[0]).any() else ""))
        out[-1] = out[-1].rstrip()
    out.append("")
    return out


#: The arc of the under-arc check: the bottom half only, so that the clockwise motion on the front
#: of the top half (where the incoming flow splits) is not counted as flow under the pipe.
BOTTOM_ARC = (180.0, 360.0)


def under_arc_check(study: Study, min_beta: float = 1.5, arc: tuple[float, float] = BOTTOM_ARC) -> pd.DataFrame:
    """Whether the call rests on the flux it should: per run at ``beta >= min_beta`` (where the
    paper has Monoflow-up), the under share and call from drumlig's classifier on the run's mean
    ring profile, with the default ``under_arc`` (the whole ring) and with ``arc``; and where along
    the ring the clockwise flux lies (the fraction on the top half's front, and on 180-252 deg,
    the back of the bottom). Seeds are kept apart: this checks the rule, not the point."""
    if study.profiles is None:
        return pd.DataFrame()
    rows = []
    for r in study.called[study.called["beta"] >= min_beta - 1e-9].sort_values(["config", "rpm", "beta"]).itertuples():
        prof = study.profiles[study.profiles["run"] == r.run]
        if prof.empty:
            continue
        whole_call, bottom = classify(prof), classify(prof, RegimeOptions(under_arc=arc))
        whole = whole_call.evidence
        theta = np.asarray(whole["theta_mid"], float)
        under = np.asarray(whole["under_flux_per_bin"], float)
        total = under.sum()
        rows.append({"config": r.config, "rpm": r.rpm, "beta": r.beta, "run": r.run,
                     "s": whole["under_share"], "regime": whole_call.regime,
                     "s_arc": bottom.evidence["under_share"], "regime_arc": bottom.regime,
                     "front_top": float(under[theta < 180].sum() / total) if total > 0 else math.nan,
                     "back_bottom": float(under[(theta > 180) & (theta < 252)].sum() / total) if total > 0 else math.nan})
    return pd.DataFrame(rows)


def under_arc_markdown(check: pd.DataFrame, arc: tuple[float, float] = BOTTOM_ARC, s_low: float = S_LOW) -> list[str]:
    if check.empty:
        return []
    out = ["## The rule's under arc", "",
           "drumlig counts clockwise motion anywhere on the ring as flow under the pipe (the rotating bed",
           "only moves counter-clockwise). Part of it is on the front of the top half, where the incoming",
           f"flow splits. Here the same classifier counts only the bottom half ({arc[0]:g}-{arc[1]:g} deg), on each run's",
           f"mean profile, at the fills where the paper has Monoflow-up. A check of the rule, not a change to it: MU is s < {s_low:g}.", "",
           "| point | run | s, whole ring → bottom half | call | share of the clockwise flux on the top half's front | "
           "on the back of the bottom (180-252 deg) |",
           "|---|---|---|---|---|---|"]
    out += [f"| {r.config} {r.rpm:g} rpm β {r.beta:g} | {r.run} | {r.s:.3f} → {r.s_arc:.3f} | "
            f"{r.regime} → {r.regime_arc} | {r.front_top:.2f} | {r.back_bottom:.2f} |" for r in check.itertuples()]
    moved = check[check["regime"] != check["regime_arc"]]
    out += ["", f"{len(moved)} of {len(check)} calls change with the bottom half alone"
            + (": " + ", ".join(f"{r.config} {r.rpm:g} rpm β {r.beta:g}" for r in moved.itertuples()) if len(moved) else "")
            + f"; s falls by {(check['s'] - check['s_arc']).min():.3f} to {(check['s'] - check['s_arc']).max():.3f}.", ""]
    return out


def froude_markdown(effect: pd.DataFrame, s_low: float = S_LOW) -> list[str]:
    """The Froude section of the cause table (lines of Markdown; none without a column)."""
    if effect.empty:
        return []
    out = ["## The Froude number, from the campaign's columns", "",
           "Not a separate run: the campaign's own points at two or more speeds, same pipe and beta. ds/dFr is",
           "a line through every speed, weighted by the points' errors: a summary of the direction only, since",
           "s is far from straight in Fr near a threshold. The grid's Froude numbers bracket the 0.134 and",
           "0.274 the paper quotes. 'lowest s' is the smallest under share over the speeds, the one a",
           f"boundary to MU (s < {s_low:g}) would reach first.", "",
           "| pipe | β | speeds (Fr) | calls | s at the slowest → fastest | ds/dFr | lowest s (rpm) | verdict |",
           "|---|---|---|---|---|---|---|---|"]
    for r in effect.itertuples():
        out.append(f"| {r.config} | {r.beta:g} | {r.n_speeds} ({r.fr_min:.3f}-{r.fr_max:.3f}) | {r.regimes} | "
                   f"{_pm(r.s_first, r.s_first_err)} → {_pm(r.s_last, r.s_last_err)} | "
                   f"{_pm(r.slope, r.slope_err, 2, signed=True)} | {r.s_min:.3f} ({r.s_min_rpm:g}) | {r.verdict} |")
    moved = effect[effect["moves"].astype(bool)]
    low = effect.loc[effect["s_min"].idxmin()]
    out += ["", f"Over the grid's speeds, s moves with Fr at {len(moved)} of {len(effect)} (pipe, β) columns "
            f"({(moved['slope'] > 0).sum()} rising, {(moved['slope'] < 0).sum()} falling); its lowest value is "
            f"{low['s_min']:.3f} ({low['config']} {low['s_min_rpm']:g} rpm β {low['beta']:g}), "
            f"{'below' if low['gap_to_mu'] < 0 else 'above'} the MU threshold by {abs(low['gap_to_mu']):.3f}.", ""]
    return out


def _threshold_distance(name: str, d: float, lo: float, hi: float) -> str:
    """A threshold's distance ``d`` in beta at the local slope, stated only inside the fitted
    span ``[lo, hi]`` (relative to the point): s(beta) is far from straight, so a line carried
    further says nothing."""
    if lo - 1e-9 <= d <= hi + 1e-9:
        return f"At that slope the {name} threshold lies {d:+.2f} in β from this point."
    return f"The {name} threshold lies beyond the fitted span (a straight line would put it {d:+.1f} away)."


def _md_cell(text: str) -> str:
    """Text for a Markdown table cell: a boundary's 'MD|BF' would otherwise split the cell."""
    return text.replace("|", r"\|")


def _seeds(n: float) -> str:
    return f" ({n:.0f} seeds)" if np.isfinite(n) and n > 1 else ""


def _pm(v: float, e: float, digits: int = 3, signed: bool = False) -> str:
    if not np.isfinite(v):
        return "n/a"
    f = f"{{:{'+' if signed else ''}.{digits}f}}"
    return f.format(v) + (f" ± {e:.{digits}f}" if np.isfinite(e) else "")


def causes_markdown(shares: pd.DataFrame, bounds: pd.DataFrame, cpu_s: float | None = None,
                    s_low: float = S_LOW, s_high: float = S_HIGH, froude_fx: pd.DataFrame | None = None,
                    arc_check: pd.DataFrame | None = None, threshold_fx: pd.DataFrame | None = None) -> str:
    """The cause table: one row per cause, what it does to the under share at each point run, the
    iso-share shift in beta it implies, and the boundary shifts where a boundary is bracketed."""
    lines = ["| cause | change | point | call (baseline → cause) | under share s (baseline → cause) | ds | "
             "iso-share shift in beta | verdict | surface angle, deg (baseline → cause) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for cause, grp in shares.groupby("cause", sort=False):
        what = CAUSES.get(cause, ("?", {}))[0]
        for i, r in enumerate(grp.itertuples()):
            lines.append(
                f"| {'`' + cause + '`' if i == 0 else ''} | {what if i == 0 else ''} | {r.config} {r.rpm:g} rpm "
                f"β {r.beta:g} | {r.baseline_regime} → {r.regime} | {_pm(r.baseline_s, r.baseline_s_err)}"
                f"{_seeds(r.baseline_n_seeds)} → {_pm(r.s, r.s_err)}{_seeds(r.n_seeds)} | "
                f"{_pm(r.ds, r.ds_err, signed=True)} | "
                f"{_pm(r.beta_shift, r.beta_shift_err, 2, signed=True)} | {r.verdict} | "
                f"{_pm(r.baseline_repose, math.nan, 1)} → {_pm(r.repose, math.nan, 1)} |")
    out = ["# Why the map differs from the paper's: the shift per cause", "",
           "Written by `python bench/paper_study.py causes shift CAUSE_RUNS --baseline SUMMARY --out FILE`.",
           "Each cause is one change to the campaign's scene, run at the same preset; the baseline is",
           "the campaign's run at the same pipe, speed and beta. The regime call is a threshold on the",
           f"under share s = F_under / (F_over + F_under): MU below {s_low:g}, MD above {s_high:g}. So a cause moves",
           "a boundary by moving s. ds is the cause's s minus the baseline's, the two errors in quadrature.",
           "A point's s is averaged over its seeds; its error is the revolution spread (at least the spread",
           "pooled over all runs, since a two-revolution run's own spread is a one-degree-of-freedom",
           "estimate) and the seed spread where there are two seeds, in quadrature. The iso-share shift is",
           "-ds / k, with k = ds/dbeta the baseline's local slope",
           "(a line through the point and its nearest neighbour in β on each side, weighted by their errors). It is",
           "how far in beta the lines of constant s, and so the boundaries, move to first order. A",
           "positive shift moves them to higher beta. Where k is within two standard errors of zero, s",
           "is flat in beta and sets no scale (n/a): ds alone is the measurement. The surface angle is",
           "the dynamic angle of repose of the bed's free surface (drumlig's analysis, seeds averaged).", ""]
    out += lines + [""]
    if not shares.empty:
        cols = shares.dropna(subset=["slope"]).drop_duplicates(["config", "rpm", "beta"])
        if not cols.empty:
            out += ["Baseline columns (the scale against which a shift is read):", ""]
            for r in cols.itertuples():
                far = (" ".join(_threshold_distance(name, d, r.slope_lo - r.beta, r.slope_hi - r.beta)
                                for name, d in (("MU", r.beta_to_mu), ("MD", r.beta_to_md)))
                       if np.isfinite(r.beta_to_mu) else
                       "The slope is within two standard errors of zero: s is flat in β here.")
                out.append(f"- {r.config} {r.rpm:g} rpm, β {r.beta:g}: s = {_pm(r.baseline_s, r.baseline_s_err)}, "
                           f"k = {_pm(r.slope, r.slope_err)} per unit β over {r.slope_n} betas "
                           f"(β {r.slope_lo:g} to {r.slope_hi:g}). {far}")
            out.append("")
    if not bounds.empty:
        out += ["Boundaries bracketed by the cause runs (beta: the midpoint of the two calls, ± half their step; "
                "s crossing: where s reaches the call's threshold on a line between them, inside the bracket by "
                "construction and with no error bar of its own):", "",
                "| cause | config | Fr | boundary | beta | baseline beta | shift | s crossing (baseline → cause) | "
                "its shift | verdict |", "|---|---|---|---|---|---|---|---|---|---|"]
        out += [f"| `{r.cause}` | {r.config} | {r.froude:.3f} | {_md_cell(r.boundary)} | "
                f"{_pm(r.beta, r.beta_err, 2)} | "
                f"{_pm(r.baseline_beta, math.nan, 2)} | {_pm(r.shift, r.shift_err, 2, signed=True)} | "
                f"{_pm(r.baseline_beta_iso, math.nan, 2)} → {_pm(r.beta_iso, math.nan, 2)} | "
                f"{_pm(r.iso_shift, math.nan, 2, signed=True)} | {r.verdict} |"
                for r in bounds.itertuples()]
        out.append("")
    if froude_fx is not None:
        out += froude_markdown(froude_fx, s_low)
    if arc_check is not None:
        out += under_arc_markdown(arc_check, s_low=s_low)
    if threshold_fx is not None:
        out += threshold_markdown(threshold_fx)
    if cpu_s:
        out += [f"Engine CPU of the cause runs: {cpu_s:.0f} core-s ({cpu_s / 3600:.2f} core-h).", ""]
    return "\n".join(out)


# ----------------------------------------------------------------------------------- progress


def higher_fidelity_lines(higher: Study) -> list[str]:
    """One line per called run of a higher-fidelity record (``rerun-uncertain --at-fidelity``):
    its call, under share with its revolution spread, and the second criterion where it
    disagrees, which is what leaves a call with a clear share uncertain."""
    out = []
    for r in higher.called.sort_values(["config", "rpm", "beta"]).itertuples():
        second = getattr(r, "second_regime", None)
        spread = pd.to_numeric(getattr(r, "under_share_rev_std", np.nan), errors="coerce")
        out.append(f"{r.config} {r.rpm:g} rpm beta {r.beta:g} at {r.fidelity}: {r.regime}"
                   f"{'' if r.uncertain is False else ' (uncertain)'}, s {r.under_share:.3f}"
                   + (f" +- {spread:.3f} over {r.n_revolutions:g} revolutions" if np.isfinite(spread) else "")
                   + (f"; the second criterion says {second}" if isinstance(second, str) and second != r.regime else "")
                   + (f"; {float(r.cpu_s):.0f} core-s" if pd.notna(r.cpu_s) else ""))
    return out


def progress(study: Study, higher: Study | None = None) -> str:
    """What of the campaign is done and what is pending: stage 1 against the plan, stage 2, the
    uncertain calls (and what a higher-fidelity record ``higher`` found for them), failed or
    skipped runs, and the engine CPU the runs took."""
    df = study.summary
    called = study.called
    n_plan = len(plan_points())
    n_done1 = n_plan - len(pending_points(df))
    stage2, lines2 = extension(df)
    outward, lines_out = bracketing(df)
    reruns, lines3 = rerun_selection(df, higher=higher.summary if higher is not None else None)
    other = df[~df["has_call"]]
    cpu, lost = _cpu_total(df), _unrecorded_total(df)
    unsure = int((~certain(called["uncertain"])).sum())
    out = [f"# Progress of the paper's study ({Path(study.source).name})", "",
           f"- Stage 1: {n_done1} of {n_plan} points have a regime call.",
           f"- Stage 2 (beta 3, 4): {len(stage2)} point(s) to render now; "
           f"{sum('pending' in l for l in lines2)} column(s) still pending.",
           f"- Bracketing (one step outward where a column's end regime is not reached): "
           f"{len(outward)} point(s) to render now.",
           f"- Uncertain calls: {unsure} of {len(called)}; {len(reruns)} second-seed run(s) to render, "
           f"{sum('higher fidelity' in l for l in lines3)} point(s) for a higher fidelity.",
           f"- Runs without a call: {len(other)}"
           + (" (" + ", ".join(f"{r.run}: {r.status}" for r in other.itertuples()) + ")" if len(other) else "") + ".",
           f"- Engine CPU of the runs so far: {cpu:.0f} core-s ({cpu / 3600:.2f} core-h)"
           + (f", and about {lost:.0f} core-s more in engine sessions killed with the machine, which recorded no CPU "
              "time (their wall time times their ranks)" if lost > 0 else "") + "."
           if np.isfinite(cpu) and cpu > 0 else "- Engine CPU: not recorded in this source (collect a folder of runs).",
           f"- Fidelities: {', '.join(sorted(df['fidelity'].astype(str).unique())) or 'none'}."]
    out += [f"- Note: {n}" for n in study.notes]
    out += ["", "## Stage 2", ""] + [f"- {l}" for l in lines2]
    if lines_out:
        out += ["", "## Bracketing", ""] + [f"- {l}" for l in lines_out]
    if lines3:
        out += ["", "## Uncertain calls", ""] + [f"- {l}" for l in lines3]
    if higher is not None and not higher.called.empty:
        out += ["", f"## At a higher fidelity ({Path(higher.source).parent.name}/)", ""]
        out += [f"- {l}" for l in higher_fidelity_lines(higher)]
    return "\n".join(out) + "\n"


# ----------------------------------------------------------------------------------- CLI


def _write_grid(path: str | None, tables: list[dict[str, Any]], header: str) -> None:
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        write_atomic(Path(path), grid_toml(tables, header))
        print(f"wrote {path} ({len(tables)} points)")


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="paper_study.py", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)

    def src_args(p, out_default=None):
        p.add_argument("src", help="folder of runs, collected summary.csv, or a summary table")
        p.add_argument("--regimes", help="recomputed calls to lay over the summary's (bench/recompute_regimes.py --csv)")
        p.add_argument("--assume-fidelity", help="the fidelity of a source that does not record it")
        p.add_argument("--fidelity", help="use only the runs of this fidelity label")
        if out_default is not None:
            p.add_argument("--out", default=out_default)

    p = sub.add_parser("plan", help="print the stage-1 grid and the commands")
    p.add_argument("--write", nargs="?", const=str(GRID_FILE), help="write the grid file (default bench/paper_study_grid.toml)")
    p = sub.add_parser("extend", help="stage 2: beta 3, 4 where MU has not appeared by beta 2")
    src_args(p)
    p.add_argument("--write", help="grid file to write")
    p = sub.add_parser("bracket", help="one step outward (beta 5, 6, ...; -1.5, -2, ...) where a column's end "
                                       "regime is not reached; again after each step")
    src_args(p)
    p.add_argument("--write", help="grid file to write")
    p = sub.add_parser("rerun-uncertain", help="the uncertain calls, at a second seed")
    src_args(p)
    p.add_argument("--write", help="grid file to write")
    p.add_argument("--seed", type=int, default=SECOND_SEED)
    p.add_argument("--at-fidelity", help="write the points that need a higher fidelity instead, with the command "
                                         "that renders them at this preset into runs-PRESET/")
    p.add_argument("--higher", help="the collected record of the higher-fidelity reruns (summary.csv): "
                                    "its points are not listed again")
    p = sub.add_parser("pending", help="the stage-1 points still without a call, most wanted first")
    p.add_argument("src", nargs="?", help="collected summary.csv or folder of runs (none: the whole plan)")
    p.add_argument("--first", type=int, help="only the N most wanted")
    p.add_argument("--fidelity", default=PRESET, help=f"the calls that count as done (default {PRESET}, the campaign's)")
    p.add_argument("--write", help="grid file to write")
    p = sub.add_parser("progress", help="what is done and pending, and the CPU so far")
    src_args(p)
    p.add_argument("--out", help="markdown file to write")
    p.add_argument("--higher", help="the collected record of the higher-fidelity reruns (summary.csv)")
    p = sub.add_parser("collect", help="summary.csv + profiles.csv of a folder of runs, to commit")
    p.add_argument("runs")
    p.add_argument("--out", required=True)
    for name in ["figures", *FIGURES]:
        p = sub.add_parser(name, help="every figure" if name == "figures" else f"paper {name}")
        src_args(p, "docs/paper-study")
        p.add_argument("--no-plan", action="store_true", help="fig3: do not show pending planned points")
    p = sub.add_parser("layers", help="the flowing layer against the pipe, per run (from the collected records)")
    p.add_argument("src", help="the campaign's collected summary.csv")
    p.add_argument("--causes", help="the cause runs' collected summary.csv")
    p.add_argument("--out", help="markdown file to write")
    p = sub.add_parser("claims", help="the paper-comparison table")
    src_args(p, "docs/paper-comparison.md")
    p.add_argument("--label", help="one line naming the data, put at the top of the table")
    p = sub.add_parser("causes", help="the cause runs: plan (grid file) or shift (boundary shift per cause)")
    p.add_argument("what", choices=["plan", "shift"])
    p.add_argument("src", nargs="?", help="shift: the cause runs (folder or summary)")
    p.add_argument("--baseline", help="shift: the campaign (folder or summary)")
    p.add_argument("--write", nargs="?", const=str(CAUSES_FILE), help="plan: write the grid file")
    p.add_argument("--out", help="shift: markdown file to write")
    a = ap.parse_args(argv)

    if a.cmd == "plan":
        tables = plan_points()
        for t in tables:
            print(f"{t['geometry']['config']}  {t['motion']['rpm']:4g} rpm  Fr {froude(t['motion']['rpm']):.4f}  "
                  f"beta {t['fill']['beta']:+g}")
        print(f"{len(tables)} points; preset {PRESET} (validated by the fidelity map: docs/fidelity.md)")
        print(f"  {sweep_command('bench/paper_study_grid.toml')} [--dry-run: CPU estimate]\n"
              f"  drumlig run {RUNS} --jobs 2 --np 1\n  drumlig analyse {RUNS}")
        _write_grid(a.write, tables, _plan_header())
        return 0
    if a.cmd in ("extend", "bracket", "rerun-uncertain"):
        summary = load_study(a.src, regimes=a.regimes, assume_fidelity=a.assume_fidelity, fidelity=a.fidelity).summary
        if a.cmd == "extend":
            tables, lines = extension(summary)
            header = (f"The paper's study, stage 2: beta 3, 4 where MU has not appeared by beta 2 (from {Path(a.src).name}).\n"
                      f"Written by `python bench/paper_study.py extend`.\n  {sweep_command('THIS_FILE')}")
        elif a.cmd == "bracket":
            tables, lines = bracketing(summary)
            header = (f"The paper's study, bracketing: one step outward where a column's end regime is not reached "
                      f"(from {Path(a.src).name}).\nWritten by `python bench/paper_study.py bracket`; run it again "
                      f"after these.\n  {sweep_command('THIS_FILE')}")
        else:
            higher = load_study(a.higher, one_fidelity=False).summary if a.higher else None
            tables, lines = rerun_selection(summary, a.seed, a.at_fidelity, higher)
            header = (f"The uncertain calls of {Path(a.src).name} at seed root {a.seed}.\n"
                      f"Written by `python bench/paper_study.py rerun-uncertain`.\n  {sweep_command('THIS_FILE')}")
            if a.at_fidelity:
                header = (f"The points of {Path(a.src).name} whose seeds disagree or stay uncertain, for preset "
                          f"{a.at_fidelity}.\nWritten by `python bench/paper_study.py rerun-uncertain --at-fidelity "
                          f"{a.at_fidelity}`.\n  {sweep_command('THIS_FILE', 'runs-' + a.at_fidelity + '/', a.at_fidelity)}")
        print("\n".join(lines) or "nothing to do")
        print(f"{len(tables)} point(s) to run")
        if tables:
            if a.cmd == "rerun-uncertain" and a.at_fidelity:
                print(f"  higher fidelity: {sweep_command(a.write or 'GRID', 'runs-' + a.at_fidelity + '/', a.at_fidelity)}")
            else:
                print(f"  {sweep_command(a.write or 'GRID')} && drumlig run {RUNS} --jobs 2 --np 1 && drumlig analyse {RUNS}")
        _write_grid(a.write, tables, header)
        return 0
    if a.cmd == "pending":
        summary = load_study(a.src, fidelity=a.fidelity).summary if a.src else None
        tables = pending_points(summary)
        total = len(tables)
        tables = tables[: a.first] if a.first is not None else tables
        for t in tables:
            print(f"{t['geometry']['config']}  {t['motion']['rpm']:4g} rpm  beta {t['fill']['beta']:+g}")
        print(f"{len(tables)} of the {total} stage-1 point(s) without a call"
              + (f" ({Path(a.src).name})" if a.src else ""))
        header = (f"The paper's study: {len(tables)} of the {total} stage-1 points without a call in "
                  f"{Path(a.src).name if a.src else 'nothing yet'}, most wanted first.\n"
                  "Written by `python bench/paper_study.py pending`.\n"
                  f"  {sweep_command('THIS_FILE')}\n  drumlig run {RUNS} --jobs 2 --np 1")
        _write_grid(a.write, tables, header)
        return 0
    if a.cmd == "progress":
        text = progress(load_study(a.src, a.regimes, a.assume_fidelity, a.fidelity, one_fidelity=False),
                        load_study(a.higher, one_fidelity=False) if a.higher else None)
        print(text, end="")
        if a.out:
            write_atomic(Path(a.out), text)
        return 0
    if a.cmd == "collect":
        info = collect(Path(a.runs), Path(a.out))
        print(json.dumps(info))
        return 0
    if a.cmd == "layers":
        sources = [("The campaign", load_study(a.src))]
        if a.causes:
            sources.append(("The cause runs", load_study(a.causes, one_fidelity=False)))
        text = layers_markdown(sources)
        print(text, end="")
        if a.out:
            write_atomic(Path(a.out), text)
            for f in fig_layer(sources, Path(a.out).parent).files:
                print(f"wrote {f}")
        return 0
    if a.cmd == "claims":
        study = load_study(a.src, a.regimes, a.assume_fidelity, a.fidelity)
        rows = claims(study)
        write_atomic(Path(a.out), claims_markdown(study, rows, a.label))
        for r in rows:
            print(f"{r.verdict:>14}  {r.text}")
        print(f"wrote {a.out}")
        return 0
    if a.cmd == "figures" or a.cmd in FIGURES:
        study = load_study(a.src, a.regimes, a.assume_fidelity, a.fidelity)
        names = list(FIGURES) if a.cmd == "figures" else [a.cmd]
        for n in study.notes:
            print(f"note: {n}")
        for n in names:
            res = FIGURES[n](study, Path(a.out), plan=not a.no_plan) if n == "fig3" else FIGURES[n](study, Path(a.out))
            for line in res.notes:
                print(f"{n}: {line}")
            for f in res.files:
                print(f"wrote {f}")
        return 0
    if a.cmd == "causes":
        if a.what == "plan":
            tables = cause_points()
            by = {}
            for t in tables:
                by[t["name"].split("_")[0]] = by.get(t["name"].split("_")[0], 0) + 1
            for cause, (what, _) in CAUSES.items():
                print(f"{cause:9s} {by.get('cause-' + cause, 0):3d} runs  {what}")
            print(f"{len(tables)} runs; {sweep_command('bench/paper_study_causes.toml', 'runs-causes/')}")
            _write_grid(a.write, tables, "Cause runs of the paper's study: why a boundary differs from the paper's.\n"
                        "Written by `python bench/paper_study.py causes plan --write` (do not edit by hand).\n"
                        f"  {sweep_command('bench/paper_study_causes.toml', 'runs-causes/')}\n"
                        "  drumlig run runs-causes/ --jobs 2 --np 1 && drumlig analyse runs-causes/\n"
                        "  python bench/paper_study.py collect runs-causes/ --out docs/paper-study/data/causes\n"
                        "  python bench/paper_study.py causes shift docs/paper-study/data/causes/summary.csv "
                        "--baseline docs/paper-study/data/summary.csv --out docs/paper-study/causes.md")
            return 0
        if not a.src or not a.baseline:
            ap.error("causes shift needs SRC and --baseline")
        cause_study, baseline = load_study(a.src, one_fidelity=False), load_study(a.baseline)
        cpu = _cpu_total(cause_study.summary)
        text = causes_markdown(cause_share_shifts(cause_study, baseline), cause_shifts(cause_study, baseline),
                               None if math.isnan(cpu) else cpu,
                               froude_fx=froude_effect(baseline, floor=share_floor(cause_study, baseline)),
                               arc_check=under_arc_check(baseline), threshold_fx=threshold_effect(baseline))
        print(text)
        if a.out:
            write_atomic(Path(a.out), text)
        return 0
    return 2


if __name__ == "__main__":
    try:
        sys.exit(main())
    except DrumligError as err:  # one line, exit 1, as the drumlig CLI
        sys.exit(f"paper_study.py: {err}")
