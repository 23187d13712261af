"""Analyse one run folder: ring profile, zones, regime call, section map, figures and VTK files.

:func:`analyse_run` reads one run folder's dumps (the frames :mod:`drumlig.analyse.frames`
chooses) and writes every result into ``<run>/analysis/``.  Nothing here prints or exits.

Two passes over the frames, MDAnalysis-style (prepare / one frame at a time / conclude):

* ring dumps of the chosen revolutions -> :class:`~drumlig.analyse.fields.ring.RingAverage` (velocity per
  bin, voxel packing, averaged within each revolution then over revolutions);
* full dumps inside the same time window -> :class:`~drumlig.analyse.fields.section.SectionField`
  (velocity and solid fraction map of the cross-section, and its angle of repose).

Then :func:`drumlig.analyse.regime.zone_metrics` and :func:`drumlig.analyse.regime.classify` (with the
per-revolution profiles, which give each call its margins in revolution spreads). A regime that cannot be called (a still bed) or a free
surface that cannot be fitted is recorded with its reason instead of failing the analysis.

Files of ``<run>/analysis/`` (the folder is built beside and swapped in whole, so a crash
leaves the previous results intact)::

    ring_profile.csv        profile over revolutions (mean and std per bin)
    ring_per_revolution.csv one row per (revolution, bin)
    zones.json              zone I/II peaks, zone III extent, thresholds
    regime.json             call, rule, reason, margins, uncertain flag, second criterion,
                            evidence, thresholds (or the reason for no call)
    section.csv             cross-section map (cell centres x, y in m)
    repose.json             angle of repose fit of the section map (or why there is none)
    options.json            options (asked and resolved), cache key, versions, dump files and
                            the timesteps used, field parameters, timings
    renewal.csv             contact renewal per bin: visits, residence, renewal rate, h
    renewal.json            pipe averages, residence distribution, material values, assumptions
    renewal.png             h and residence per bin
    ring_profile.png        paper Fig. 4          section_map.png   paper Fig. 2
    ring.vtu  section.vtu   particles_last.vtu (the last full frame of the run)

Cache: the key hashes the resolved options, the run id, the dump files (names, sizes, mtimes)
and the drumlig version; when ``options.json`` holds the same key the results are read back
from these files instead of recomputed (``force=True`` recomputes).
"""

from __future__ import annotations

import hashlib
import json
import math
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import pandas as pd

from drumlig import __version__
from drumlig.analyse import export, heat, plots, series
from drumlig.analyse.fields.ring import RingAverage, RingField, free_fall_speed
from drumlig.analyse.fields.section import SectionField
from drumlig.analyse.frames import FramePlan, plan_frames, read_checked
from drumlig.analyse.layer import FlowingLayer, layer_of_map
from drumlig.analyse.options import SECTION_MIN_COUNT, AnalysisOptions
from drumlig.analyse.renewal import ContactRenewal, renewal_report
from drumlig.analyse.regime import (
    RegimeCall,
    RegimeOptions,
    ZoneMetrics,
    ZoneOptions,
    classify,
    summary_record,
    zone_metrics,
)
from drumlig.analyse.regions import BedRegions, bed_regions
from drumlig.analyse.surface import SurfaceShape, outline_gap, outline_of_map, shape_of_repose
from drumlig.dump import FrameIndex
from drumlig.errors import AnalysisError, ConfigError
from drumlig.files import plain, recover_folder, swap_folder, write_atomic
from drumlig.layout import ANALYSIS_DIR, ANALYSIS_FILES, HEAT_FILES, PVD_FILE, SERIES_DIR
from drumlig.render.record import RunRecord

__all__ = ["Progress", "RunAnalysis", "analyse_run", "cache_key"]

#: A progress callback: ``(frames done, frames in all)``.
Progress = Callable[[int, int], None]


@dataclass
class RunAnalysis:
    """The results of one run (as written in ``<run>/analysis/``).

    Attributes
    ----------
    run_dir : Path
    options : AnalysisOptions
        As asked; ``record["resolved"]`` holds the values used.
    profile : DataFrame
        Ring profile, one row per bin (columns of :class:`~drumlig.analyse.fields.ring.RingAverage`).
    per_revolution : DataFrame
        One row per (revolution, bin).
    zones : ZoneMetrics
    regime : RegimeCall or None
        None when no regime could be called; ``regime_error`` then says why.
    regime_error : str or None
    section : DataFrame
        Cross-section map (``x, y`` cell centres in m, ``vx, vy, speed`` m/s, ``count``,
        ``solid_fraction``).
    repose : dict
        ``angle`` (degrees), ``residual`` (m), ... of the free-surface fit, or ``angle`` None
        and ``error``.
    record : dict
        The content of ``options.json``.
    from_cache : bool
        True when read back from ``analysis/`` instead of computed.
    """

    run_dir: Path
    options: AnalysisOptions
    profile: pd.DataFrame
    per_revolution: pd.DataFrame
    zones: ZoneMetrics
    regime: RegimeCall | None
    regime_error: str | None
    section: pd.DataFrame
    repose: dict[str, Any]
    record: dict[str, Any]
    from_cache: bool = False
    #: contact renewal per bin (:func:`drumlig.analyse.renewal.heat_table`); empty when not computed
    renewal: pd.DataFrame | None = None
    #: ``renewal.json``: pipe averages, ring statistics, material values, assumptions (or the reason)
    renewal_summary: dict[str, Any] | None = None
    #: ``heat.json`` of a run with [heat] (docs/heat.md); None without heat.
    heat: dict[str, Any] | None = None
    #: The heat tables and summary to write (:class:`~drumlig.analyse.heat.HeatResult`); None from the cache.
    heat_result: Any = None

    @property
    def folder(self) -> Path:
        """``<run>/analysis``."""
        return self.run_dir / ANALYSIS_DIR

    @property
    def files(self) -> dict[str, Path]:
        """Result files by role (see :data:`ANALYSIS_FILES`)."""
        return {role: self.folder / name for role, name in ANALYSIS_FILES.items()}

    @property
    def layer(self) -> FlowingLayer | None:
        """The flowing layer against the pipe, read off the section map and its fitted surface
        (:func:`drumlig.analyse.layer.layer_of_map`, at ``options.layer``; milliseconds, so not
        stored). None without a surface fit, for results recorded without the drum's speed, or
        for a map the reading cannot use (a hand-edited ``section.csv`` with repeated cells): the
        layer is a by-product and never fails an analysis."""
        run = self.record.get("run", {})
        if not all(isinstance(run.get(k), (int, float)) for k in ("drum_radius", "pipe_radius", "omega")):
            return None
        try:
            return layer_of_map(self.section, self.repose, float(run["drum_radius"]), float(run["pipe_radius"]),
                                float(run["omega"]), self.options.layer)
        except (KeyError, ValueError):
            return None

    @property
    def surface(self) -> SurfaceShape | None:
        """The free surface's bow and S (:func:`drumlig.analyse.surface.shape_of_repose`), from
        the columns of the repose fit; None without a fit."""
        return shape_of_repose(self.repose)

    @property
    def outline(self) -> dict[str, Any] | None:
        """The outline of the flow, the free surface at ``options.outline_threshold`` of the bulk
        (:func:`drumlig.analyse.surface.outline_of_map`, keyed as ``repose``; milliseconds, so not
        stored). None without a repose fit or the drum's radii, or for a map that is not a square
        grid (a hand-edited ``section.csv``): like the layer, never fails an analysis."""
        run = self.record.get("run", {})
        if not all(isinstance(run.get(k), (int, float)) for k in ("drum_radius", "pipe_radius")):
            return None
        try:
            return outline_of_map(self.section, self.repose, float(run["drum_radius"]), float(run["pipe_radius"]),
                                  self.options.outline_threshold, self._section_cell)
        except (KeyError, TypeError, ValueError, AnalysisError):
            return None

    @property
    def regions(self) -> BedRegions | None:
        """The bed's central zone (the slow eye), its band and the drum's plug
        (:func:`drumlig.analyse.regions.bed_regions`, at ``options.central_speed_fraction``, the
        material at ``options.outline_threshold``).
        None without the map's bulk or the drum's radius and speed, or with a recorded cell unlike
        the map's: never fails an analysis."""
        run = self.record.get("run", {})
        try:  # bed_regions refuses a missing or non-numeric bulk, speed or radius (a ConfigError)
            return bed_regions(self.section, self.repose.get("bulk"), run.get("omega"), run.get("drum_radius"),
                               speed_fraction=self.options.central_speed_fraction,
                               threshold=self.options.outline_threshold, cell_size=self._section_cell)
        except (KeyError, ValueError, AnalysisError):  # ConfigError is a ValueError
            return None

    @property
    def _section_cell(self) -> float | None:
        """The exact section cell the map was made with (m), None where the record lacks it."""
        cell = self.record.get("resolved", {}).get("section_cell")
        return cell if isinstance(cell, float) else None

    @property
    def n_revolutions(self) -> int:
        return int(self.profile["n_revolutions"].iloc[0])

    @property
    def n_frames(self) -> int:
        return int(self.profile["n_frames"].iloc[0])

    def summary(self) -> dict[str, Any]:
        """One summary row: run, control parameters, regime, zone figures and the evidence."""
        run = self.record["run"]
        ev = self.regime.evidence if self.regime is not None else {}
        row = {
            "run": self.run_dir.name,
            "path": str(self.run_dir),
            "id": run["id"],
            "froude": run["froude"],
            "rpm": run["rpm"],
            "beta": run["beta"],
            "ratio": run["ratio"],
            "config": run["config"],
            "fidelity": run.get("fidelity"),
            "status": "cached" if self.from_cache else "analysed",
            "reason": self.regime_error,
        }
        row.update(summary_record(self.zones, self.regime))
        row.update(
            {
                "rule": self.regime.rule if self.regime is not None else None,
                "zone1_peak_std": self.zones.zone1_peak_std,
                "zone2_peak_std": self.zones.zone2_peak_std,
                "zone3_run_extent": self.zones.zone3_run_extent,
                "F_over": _num(ev.get("F_over")),
                "F_under": _num(ev.get("F_under")),
                "depleted_top_back_deg": _num(ev.get("depleted_top_back_deg")),
                "depleted_total_deg": _num(ev.get("depleted_total_deg")),
                "depletion_threshold": self.zones.depletion_threshold,
                "under_share_rev_std": _num(ev.get("under_share_rev_std")),
                "rev_agreement": _num(ev.get("rev_agreement")),
                "angle_of_repose": _num(self.repose.get("angle")),
                **_surface_row(self.surface),
                **_outline_row(self.outline, self.repose),
                **_central_row(self.regions),
                "n_revolutions": self.n_revolutions,
                "n_frames": self.n_frames,
                "voxel_size": self.record["resolved"]["voxel_size"],
            }
        )
        row.update(_layer_row(self.layer))
        row.update(_renewal_row(self.renewal_summary))
        if self.heat is not None:  # only runs with [heat] gain these columns
            row.update({f"heat_{k}": _num(self.heat.get(k)) for k in ("heat_rate", "flux", "h", "nusselt", "bed_temperature")})
        return row


def _layer_row(layer: FlowingLayer | None) -> dict[str, float]:
    """The flowing-layer columns of a summary row (m; NaN without a surface fit)."""
    if layer is None:
        return dict.fromkeys(("layer_depth", "layer_zero_depth", "layer_pipe_bottom_depth", "layer_reach"), math.nan)
    return {"layer_depth": layer.depth, "layer_zero_depth": layer.zero_depth,
            "layer_pipe_bottom_depth": layer.pipe_bottom_depth, "layer_reach": layer.reach}


def _surface_row(shape: SurfaceShape | None) -> dict[str, float]:
    """The surface-shape columns of a summary row (m; NaN without a surface fit)."""
    keys = ("surface_bow", "surface_s", "surface_residual", "surface_step")
    if shape is None:
        return dict.fromkeys(keys, math.nan)
    return dict(zip(keys, (shape.bow, shape.s, shape.residual, shape.largest_step)))


def _outline_row(outline: dict[str, Any] | None, repose: dict[str, Any]) -> dict[str, float]:
    """The outline columns of a summary row: its angle (deg), as the surface columns its shape
    (m), and its gap over the repose fit's surface (m, :func:`drumlig.analyse.surface.outline_gap`);
    NaN without an outline."""
    shape = shape_of_repose(outline) if outline else None
    row = {"outline_angle": _num(outline.get("angle")) if outline else math.nan}
    surface = _surface_row(shape)
    for key in ("bow", "s", "residual", "step"):
        row[f"outline_{key}"] = surface[f"surface_{key}"]
    row["outline_gap"] = outline_gap(outline, repose)
    return row


def _central_row(regions: BedRegions | None) -> dict[str, float]:
    """The central-zone columns of a summary row (areas m^2, radii m; NaN without a map)."""
    keys = ("material_area", "central_slow_area", "central_slow_radius", "central_plug_area", "central_plug_radius")
    if regions is None:
        return dict.fromkeys(keys, math.nan)
    return dict(zip(keys, (regions.material_area, regions.slow_area, regions.slow_radius, regions.plug_area,
                           regions.plug_radius)))


def _renewal_row(summary: dict[str, Any] | None) -> dict[str, float]:
    """The contact-renewal columns of a summary row (NaN when there is no estimate)."""
    pipe = (summary or {}).get("pipe") or {}
    ring = (summary or {}).get("ring") or {}
    return {
        "h_pipe": _num(pipe.get("h_pipe")),
        "h_pipe_age": _num(pipe.get("h_pipe_age")),
        "h_pipe_ring": _num(pipe.get("h_pipe_ring")),
        "ring_residence_mean": _num(ring.get("residence_mean")),
        "ring_renewal_rate": _num(ring.get("renewal_rate")),
    }


def _num(x: Any) -> float:
    return float(x) if x is not None else math.nan


class _FramePass:
    """A pass over frames: ``prepare()``, ``single_frame(time, frame)`` per frame, ``conclude()``."""

    def prepare(self) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def single_frame(self, time: float, frame) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def conclude(self) -> None:  # pragma: no cover - interface
        raise NotImplementedError


class _RingPass(_FramePass):
    """Ring profile per revolution and over revolutions (velocity per bin, voxel packing)."""

    def __init__(self, record: RunRecord, resolved: dict[str, Any], plan: FramePlan):
        d = record.derived
        field_ = RingField(
            float(d.pipe_radius),
            resolved["ring_width"],
            tuple(resolved["z_range"]),
            resolved["n_bins"],
            resolved["voxel_size"],
            speed_scale=free_fall_speed(float(record.inputs["geometry"]["drum_radius"])),
            periodic_z=tuple(d.z_range) if resolved["periodic_z"] else None,
            packing_method=resolved["packing_method"],
        )
        self.average = RingAverage(field_, float(d.omega), plan.t_start, period=plan.period,
                                   packing_every=resolved.get("packing_every", 1))

    def prepare(self) -> None:
        self.average.prepare()

    def single_frame(self, time: float, frame) -> None:
        self.average.accumulate_frame(time, frame)

    def conclude(self) -> None:
        self.average.conclude()


class _SectionPass(_FramePass):
    """Time-averaged cross-section map of the full dumps."""

    def __init__(self, record: RunRecord, resolved: dict[str, Any]):
        self.field = SectionField(
            float(record.inputs["geometry"]["drum_radius"]),
            resolved["section_cell"],
            tuple(resolved["z_range"]),
            solid=resolved["section_solid"],
            voxel_size=resolved["voxel_size"] if resolved["section_solid"] == "voxel" else None,
        )

    def prepare(self) -> None:
        self.field.prepare()

    def single_frame(self, time: float, frame) -> None:
        self.field.accumulate_frame(time, frame)

    def conclude(self) -> None:
        self.field.conclude()


class _RenewalPass(_FramePass):
    """Bead visits to the ring, followed by id (:class:`~drumlig.analyse.renewal.ContactRenewal`)."""

    def __init__(self, record: RunRecord, resolved: dict[str, Any]):
        self.field = ContactRenewal(float(record.derived.pipe_radius), resolved["ring_width"],
                                    tuple(resolved["z_range"]), resolved["n_bins"])
        self.error: str | None = None

    def prepare(self) -> None:
        self.field.prepare()
        self.error = None

    def single_frame(self, time: float, frame) -> None:
        if self.error is not None:
            return
        if "id" not in frame:
            self.error = "the ring dumps have no id column: beads cannot be followed"
            return
        self.field.accumulate(time, frame["id"], frame.xyz())

    def conclude(self) -> None:
        if self.error is None:
            try:
                self.field.conclude()
            except AnalysisError as exc:
                self.error = str(exc)


class _Passes(_FramePass):
    """Several passes over the same frames, each frame read once."""

    def __init__(self, *passes: _FramePass):
        self.passes = passes

    def prepare(self) -> None:
        for p in self.passes:
            p.prepare()

    def single_frame(self, time: float, frame) -> None:
        for p in self.passes:
            p.single_frame(time, frame)

    def conclude(self) -> None:
        for p in self.passes:
            p.conclude()


def _run_pass(
    p: _FramePass, entries: Sequence[FrameIndex], times: Sequence[float], columns, tick: Callable[[], None],
    plan: FramePlan, skip_bad: bool = False,
) -> float:
    """Drive one pass over the frames; returns the seconds spent reading them. Every frame is
    checked (:func:`~drumlig.analyse.frames.read_checked`); a bad one raises, or is skipped and
    counted in ``plan.bad`` with ``skip_bad``."""
    p.prepare()
    reading = 0.0
    for entry, t in zip(entries, times):
        t0 = time.perf_counter()
        frame = read_checked(plan, entry, columns, skip_bad=skip_bad)
        reading += time.perf_counter() - t0
        if frame is not None:
            p.single_frame(t, frame)
        tick()
    p.conclude()
    return reading


def _dump_files(record: RunRecord) -> dict[str, list[dict[str, Any]]]:
    """Name, size and mtime (ns) of every ring and full dump file."""
    out = {}
    for kind in ("ring", "full"):
        files = sorted(record.path.glob(record.output[f"{kind}_dumps"]))
        stats = ((p, p.stat()) for p in files)
        out[kind] = [{"file": p.name, "size": st.st_size, "mtime_ns": st.st_mtime_ns} for p, st in stats]
    return out


def cache_key(record: RunRecord, resolved: dict[str, Any], dumps: dict[str, list[dict[str, Any]]] | None = None) -> str:
    """sha256 of (resolved options, run id, dump files with sizes and mtimes, drumlig version)."""
    payload = {
        "options": resolved,
        "run_id": record.id,
        "dumps": dumps if dumps is not None else _dump_files(record),
        "drumlig": __version__,
    }
    text = json.dumps(plain(payload), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _cached(run_dir: Path, options: AnalysisOptions, key: str) -> RunAnalysis | None:
    """The stored results if ``analysis/options.json`` holds ``key`` and every file is there."""
    folder = run_dir / ANALYSIS_DIR
    rec = _read_json(folder / ANALYSIS_FILES["options"])
    if not isinstance(rec, dict) or rec.get("key") != key:
        return None
    if not all((folder / name).is_file() for name in ANALYSIS_FILES.values()):
        return None
    try:
        regime = _read_json(folder / ANALYSIS_FILES["regime"])
        call = RegimeCall.from_dict(regime) if regime.get("regime") is not None else None
        return RunAnalysis(
            run_dir=run_dir,
            options=options,
            profile=pd.read_csv(folder / ANALYSIS_FILES["profile"]),
            per_revolution=pd.read_csv(folder / ANALYSIS_FILES["per_revolution"]),
            zones=_zones_from_dict(_read_json(folder / ANALYSIS_FILES["zones"])),
            regime=call,
            regime_error=None if call is not None else regime.get("reason"),
            section=pd.read_csv(folder / ANALYSIS_FILES["section"]),
            repose=_read_json(folder / ANALYSIS_FILES["repose"]),
            record=rec,
            from_cache=True,
            renewal=pd.read_csv(folder / ANALYSIS_FILES["renewal"]),
            renewal_summary=_read_json(folder / ANALYSIS_FILES["renewal_json"]),
            heat=_read_json(folder / HEAT_FILES["summary"]) if (folder / HEAT_FILES["summary"]).is_file() else None,
        )
    except (KeyError, TypeError, ValueError, AttributeError, pd.errors.ParserError):
        return None  # unreadable results are recomputed


def _zones_from_dict(d: dict[str, Any]) -> ZoneMetrics:
    kw: dict[str, Any] = {}
    for name in ZoneMetrics.__dataclass_fields__:
        v = d[name]
        if name == "options":
            kw[name] = ZoneOptions(**{k: (tuple(x) if k.endswith("_arc") else x) for k, x in v.items()})
        elif name == "zone3_runs":
            kw[name] = tuple(tuple(float(y) for y in r) for r in v)
        elif name.endswith("_bins"):
            kw[name] = tuple(int(b) for b in v)
        else:
            kw[name] = _num(v)
    return ZoneMetrics(**kw)


def analyse_run(
    run_dir: str | Path,
    options: AnalysisOptions | None = None,
    progress: Progress | None = None,
    *,
    force: bool = False,
    paraview: bool = True,
) -> RunAnalysis:
    """Analyse one run folder and write its results into ``<run>/analysis/``.

    Parameters
    ----------
    run_dir : str or Path
        A run folder (with ``scene.toml`` and ``dumps/``).
    options : AnalysisOptions, optional
        Defaults when omitted.
    progress : callable(done, total), optional
        Called after every frame read (ring and full frames together). Not called when the
        results come from the cache.
    force : bool
        Recompute even if ``analysis/`` holds results for the same key.
    paraview : bool
        Also write the ParaView series ``analysis/paraview/run.pvd``
        (:func:`~drumlig.analyse.series.export_series`; about 2 % of an analysis): on cached
        results only if it is missing.

    Returns
    -------
    RunAnalysis

    Raises
    ------
    RunFolderError
        Not a run folder.
    ConfigError
        An option does not fit the run (ring wider than the ring dumps, end bands too wide).
    AnalysisError
        No complete revolution after the skip, or no full dump inside it.
    DumpError
        A dump file is corrupt.
    """
    run_dir = Path(run_dir)
    opts = options if options is not None else AnalysisOptions()
    if not isinstance(opts, AnalysisOptions):
        raise ConfigError(f"options must be an AnalysisOptions, got {type(opts).__name__}")
    record = RunRecord.load(run_dir)
    recover_folder(run_dir / ANALYSIS_DIR)
    resolved = opts.resolve(record)
    dumps = _dump_files(record)
    key = cache_key(record, resolved, dumps)
    if not force:
        hit = _cached(run_dir, opts, key)
        if hit is not None:
            if _record_unkeyed_options(hit):
                _write_section_map(hit.folder, hit, record)  # it draws the outline
            hit.record["run"].setdefault("fidelity", record.fidelity)  # analysed before it was recorded
            if paraview and not (hit.folder / SERIES_DIR / PVD_FILE).is_file():
                series.export_series(run_dir, skip_bad=bool(resolved.get("skip_bad_frames", False)))
            return hit
    plan = plan_frames(record, resolved)
    result, last_frame = _compute(record, opts, resolved, plan, progress)
    result.record = _options_record(record, opts, resolved, plan, key, dumps, result.record)
    _publish_results(result, record, resolved, last_frame, paraview=paraview)
    return result


def _record_unkeyed_options(hit: RunAnalysis) -> bool:
    """Write the layer, outline and central-zone options of a cache hit into its ``options.json``
    when they differ from the stored ones: they key no cache (all are read off the stored map),
    but the record must say what the summary's ``layer_*``, ``outline_*`` and ``central_*``
    columns used. True when the
    outline's threshold changed (the section map's figure shows the outline)."""
    asked = {"layer": plain(hit.options.layer.as_dict()), "outline_threshold": float(hit.options.outline_threshold),
             "central_speed_fraction": float(hit.options.central_speed_fraction)}
    stored = hit.record.get("options", {})
    if all(stored.get(k) == v for k, v in asked.items()):
        return False
    outline_changed = stored.get("outline_threshold") != asked["outline_threshold"]
    hit.record.setdefault("options", {}).update(asked)
    write_atomic(hit.folder / ANALYSIS_FILES["options"], json.dumps(plain(hit.record), indent=1, sort_keys=True))
    return outline_changed


class _KeptFrames(_FramePass):
    """The ring frames kept for a later analysis that needs them all at once (the heat ring of a
    run with ``[heat]``), so that they are read and checked once, with the other ring passes."""

    def __init__(self) -> None:
        self.frames: list[tuple[float, Any]] = []

    def prepare(self) -> None:
        self.frames = []

    def single_frame(self, time: float, frame) -> None:
        self.frames.append((time, frame))

    def conclude(self) -> None:
        pass


def _compute(record: RunRecord, opts: AnalysisOptions, resolved: dict[str, Any], plan: FramePlan, progress: Progress | None):
    """Both passes, zones, regime and repose; returns (RunAnalysis without its record, last frame)."""
    columns = record.output["dump_columns"]
    total = len(plan.ring) + len(plan.full)
    done = [0]

    def tick() -> None:
        done[0] += 1
        if progress is not None:
            progress(done[0], total)

    t0 = time.perf_counter()
    ring = _RingPass(record, resolved, plan)
    renewal = _RenewalPass(record, resolved)
    skip_bad = bool(resolved.get("skip_bad_frames", False))
    kept = _KeptFrames() if record.scene.heat is not None else None
    ring_passes = _Passes(ring, renewal, *([kept] if kept is not None else []))
    read_ring = _run_pass(ring_passes, plan.ring, plan.ring_times, columns, tick, plan, skip_bad)
    t1 = time.perf_counter()
    section = _SectionPass(record, resolved)
    read_full = _run_pass(section, plan.full, plan.full_times, columns, tick, plan, skip_bad)
    t2 = time.perf_counter()
    profile, per_rev = ring.average.profile, ring.average.per_revolution
    zones = zone_metrics(profile, opts.zones)
    call, error = _call_regime(profile, per_rev, opts.regime)
    repose = _repose(section.field, float(record.derived.pipe_radius), float(resolved["repose_wall_clearance"]))
    last = read_checked(plan, plan.last_full, columns, skip_bad=skip_bad) if plan.last_full is not None else None
    timings = {"ring": t1 - t0, "ring_reading": read_ring, "section": t2 - t1, "section_reading": read_full}
    fields = {"ring": ring.average.params, "section": section.field.params}
    result = RunAnalysis(
        run_dir=record.path, options=opts, profile=profile, per_revolution=per_rev, zones=zones,
        regime=call, regime_error=error, section=section.field.to_dataframe(), repose=repose,
        record={"timings_s": timings, "fields": fields, "n_ignored": ring.average.n_ignored},
    )
    result.renewal, result.renewal_summary = _renewal(renewal, profile, zones, record, resolved)
    if kept is not None:
        ring_bins = {k: resolved[k] for k in ("ring_width", "n_bins", "z_range")}  # the other ring fields' bins
        result.heat_result = heat.analyse_heat(record, kept.frames, transient=plan.t_start, ring=ring_bins)
        result.heat = result.heat_result.summary
    return result, last


def _renewal(p: _RenewalPass, profile: pd.DataFrame, zones: ZoneMetrics, record: RunRecord,
             resolved: dict[str, Any]) -> tuple[pd.DataFrame, dict[str, Any]]:
    """The renewal table with its h per bin, and ``renewal.json`` (or the reason for none)."""
    return renewal_report(
        None if p.error is not None else p.field, p.error, profile.sort_values("bin")["packing"].to_numpy(float),
        {"I": zones.zone1_bins, "II": zones.zone2_bins, "III": zones.zone3_bins},
        resolved["renewal"], 2.0 * float(record.derived.radius_mean), params=p.field.params,
    )


def _call_regime(
    profile: pd.DataFrame, per_rev: pd.DataFrame, options: RegimeOptions
) -> tuple[RegimeCall | None, str | None]:
    try:
        return classify(profile, options, per_revolution=per_rev), None
    except AnalysisError as exc:
        return None, str(exc)


def _repose(section: SectionField, pipe_radius: float, wall_clearance: float) -> dict[str, Any]:
    try:
        fit = section.angle_of_repose(pipe_radius, wall_clearance=wall_clearance)
    except AnalysisError as exc:
        return {"angle": None, "error": str(exc), "wall_clearance": wall_clearance}
    return {**fit.as_dict(), "wall_clearance": wall_clearance,
            "units": "angle deg (rises towards +x), lengths m, wall_clearance section cells"}


def _options_record(record, opts, resolved, plan: FramePlan, key, dumps, extra) -> dict[str, Any]:
    inputs, d = record.inputs, record.derived
    return plain(
        {
            "key": key,
            "drumlig": __version__,
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "run": {
                "path": str(record.path), "name": record.path.name, "id": record.id,
                "froude": d.froude, "rpm": d.rpm, "omega": d.omega, "period": d.period,
                "dt": d.dt, "rotation_start_step": d.rotation_start_step,
                "beta": inputs["fill"]["beta"], "ratio": inputs["geometry"]["ratio"],
                "config": inputs["geometry"]["config"], "drum_radius": inputs["geometry"]["drum_radius"],
                "pipe_radius": d.pipe_radius, "drum_length": inputs["geometry"]["drum_length"],
                "deck_id": record.deck_id, "fidelity": record.fidelity,
                "versions": {k: v for k, v in record.run.items()
                             if k not in ("name", "id", "deck_id", "created", "fidelity")},
            },
            "options": opts.as_dict(),
            "resolved": resolved,
            "t_start": plan.t_start,
            "revolutions_used": list(plan.revolutions),
            "revolutions_dropped": list(plan.dropped),
            "revolutions_covered": plan.covered,
            "frame_gaps": {k: list(v) for k, v in plan.gaps.items()},
            "bad_frames": [{"file": p.name, "timestep": ts, "reason": why} for p, ts, why in plan.bad.frames],
            "dumps": dumps,
            "frames_used": {
                "ring": _frames_list(plan.ring, plan.ring_times),
                "full": _frames_list(plan.full, plan.full_times),
                "last_full": None if plan.last_full is None else _frames_list([plan.last_full], [None])[0],
            },
            "time_convention": "t = (timestep - rotation_start_step) * dt, s from rotation start",
            **extra,
        }
    )


def _frames_list(entries: Sequence[FrameIndex], times: Sequence[float | None]) -> list[dict[str, Any]]:
    out = []
    for e, t in zip(entries, times):
        out.append({"file": e.path.name, "timestep": e.timestep, **({} if t is None else {"time": t})})
    return out


def _publish_results(result: RunAnalysis, record: RunRecord, resolved: dict[str, Any], last_frame,
                     paraview: bool = True) -> None:
    """Write every result file into a temporary folder, then swap it in for ``analysis/``."""
    t0 = time.perf_counter()
    target = result.folder
    tmp = Path(tempfile.mkdtemp(prefix=f".{ANALYSIS_DIR}.tmp.", dir=record.path))
    try:
        tmp.chmod(0o755)
        _write_tables(tmp, result)
        _write_figures(tmp, result, record)
        _write_vtk(tmp, result, record, resolved, last_frame)
        if result.heat_result is not None:
            heat.write_heat(tmp, result.heat_result)
        result.record["timings_s"]["outputs"] = time.perf_counter() - t0
        if paraview:  # after ring.vtu and section.vtu, which the series copies
            t1 = time.perf_counter()
            series.export_series(record.path, tmp / SERIES_DIR, fields_dir=tmp,
                                 skip_bad=bool(resolved.get("skip_bad_frames", False)))
            result.record["timings_s"]["paraview"] = time.perf_counter() - t1
        (tmp / ANALYSIS_FILES["options"]).write_text(json.dumps(plain(result.record), indent=1, sort_keys=True))
        swap_folder(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _write_tables(folder: Path, r: RunAnalysis) -> None:
    r.profile.to_csv(folder / ANALYSIS_FILES["profile"], index=False)
    r.per_revolution.to_csv(folder / ANALYSIS_FILES["per_revolution"], index=False)
    r.section.to_csv(folder / ANALYSIS_FILES["section"], index=False)
    (folder / ANALYSIS_FILES["zones"]).write_text(json.dumps(plain(r.zones.as_dict()), indent=1))
    if r.regime is not None:
        regime = r.regime.as_dict()
    else:
        regime = {"regime": None, "rule": None, "reason": r.regime_error, "evidence": {},
                  "thresholds": r.options.regime.as_dict()}
    (folder / ANALYSIS_FILES["regime"]).write_text(json.dumps(plain(regime), indent=1))
    (folder / ANALYSIS_FILES["repose"]).write_text(json.dumps(plain(r.repose), indent=1))
    r.renewal.to_csv(folder / ANALYSIS_FILES["renewal"], index=False)
    (folder / ANALYSIS_FILES["renewal_json"]).write_text(json.dumps(plain(r.renewal_summary), indent=1))


def _title(run: dict[str, Any], call: RegimeCall | None) -> str:
    regime = "no call" if call is None else call.regime + (" (uncertain)" if call.uncertain else "")
    return (f"{run['name']}: Fr {run['froude']:.3g}, beta {run['beta']:g}, "
            f"Rd/Rp {plots.ratio_label(run['ratio'])} -- {regime}")


def _surfaces(r: RunAnalysis) -> dict[str, tuple[Any, Any]]:
    """The free surfaces the section map shows, by legend label: the repose fit's and the
    outline's, where there are."""
    out = {}
    outline = r.outline or {}
    for label, fit in (("surface, half the bulk", r.repose),
                       (f"outline, {outline.get('threshold_fraction', 0):g} of the bulk", outline)):
        if fit and fit.get("angle") is not None and math.isfinite(fit["angle"]):
            out[f"{label}: {fit['angle']:.1f} deg"] = (fit["x"], fit["y_surface"])
    return out


def _write_section_map(folder: Path, r: RunAnalysis, record: RunRecord) -> None:
    ax = plots.plot_section_map(r.section, float(record.inputs["geometry"]["drum_radius"]),
                                float(record.derived.pipe_radius), min_count=SECTION_MIN_COUNT,
                                title=_title(r.record.get("run", {}), r.regime), surfaces=_surfaces(r))
    plots.save(ax, folder / ANALYSIS_FILES["section_png"])


def _write_figures(folder: Path, r: RunAnalysis, record: RunRecord) -> None:
    run = r.record["run"] if "run" in r.record else {}
    title = _title(run, r.regime)
    ax = plots.plot_ring_profiles(r.profile, zones=r.zones)
    ax.figure.suptitle(title, fontsize="medium")
    plots.save(ax, folder / ANALYSIS_FILES["profile_png"])
    _write_section_map(folder, r, record)
    if r.renewal_summary.get("available"):
        ax = plots.plot_renewal(r.renewal, title=title)
    else:  # a figure that says why, so that every run has the file
        _fig, ax = plots.new_figure()
        ax.text(0.5, 0.5, f"no contact renewal: {r.renewal_summary.get('reason')}", ha="center", wrap=True)
    plots.save(ax, folder / ANALYSIS_FILES["renewal_png"])


def _write_vtk(folder: Path, r: RunAnalysis, record: RunRecord, resolved: dict[str, Any], last_frame) -> None:
    z0, z1 = resolved["z_range"]
    export.write_ring_vtk(folder / ANALYSIS_FILES["ring_vtu"], r.profile, float(record.derived.pipe_radius),
                          resolved["ring_width"], z1 - z0, z_center=0.5 * (z0 + z1))
    cell = resolved["section_cell"]
    export.write_section_vtk(folder / ANALYSIS_FILES["section_vtu"], r.section, 0.5 * (z0 + z1), cell_size=(cell, cell))
    if last_frame is not None and last_frame.natoms:
        extra = {k: last_frame[k].astype(np.int64) for k in ("id", "type") if k in last_frame}
        export.write_particles_vtk(folder / ANALYSIS_FILES["particles_vtu"], last_frame.xyz(), last_frame["radius"],
                                   last_frame.velocity(), extra=extra)
