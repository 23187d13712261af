"""Analyse run folders: ring profile, zones, regime call, section map, figures and VTK files.

:func:`analyse_run` reads one run folder's dumps and writes every result into
``<run>/analysis/``; :func:`analyse_runs` does that for every run under a folder (in parallel)
and adds the study's summary table and comparison figures. Nothing here prints or exits.

One run
-------
Frames are timed from rotation start: ``t = (timestep - rotation_start_step) * dt`` (the deck
resets the timestep to 0 when the drum starts turning; thermo time is never used). After the
transient ``t_start = skip * period``, revolution ``k`` covers
``[t_start + k P, t_start + (k + 1) P)``. A revolution is *complete* when the ring dumps reach
its last dump interval (a frame at ``t >= t_start + (k + 1) P - dt_dump``) and hold at least half
the frames a revolution should; incomplete revolutions (the single frame a run writes at its
last step, a gap in the dumps) are left out and listed in ``options.json``. At most
``revolutions`` complete revolutions are averaged, the first ones after the skip.

Two passes over the frames, MDAnalysis-style (prepare / one frame at a time / conclude):

* ring dumps of the chosen revolutions -> :class:`~drumlig.fields.ring.RingAverage` (velocity per
  bin, voxel packing, averaged within each revolution then over revolutions);
* full dumps inside the same time window -> :class:`~drumlig.fields.section.SectionField`
  (velocity and solid fraction map of the cross-section, and its angle of repose).

Then :func:`drumlig.regime.zone_metrics` and :func:`drumlig.regime.classify` (with the
per-revolution calls as evidence). A regime that cannot be called (a still bed) or a free
surface that cannot be fitted is recorded with its reason instead of failing the analysis.

Files of ``<run>/analysis/`` (the folder is built beside and swapped in whole, so a crash
leaves the previous results intact)::

    ring_profile.csv        profile over revolutions (mean and std per bin)
    ring_per_revolution.csv one row per (revolution, bin)
    zones.json              zone I/II peaks, zone III extent, thresholds
    regime.json             call, rule, reason, evidence, thresholds (or the reason for no call)
    section.csv             cross-section map (cell centres x, y in m)
    repose.json             angle of repose fit of the section map (or why there is none)
    options.json            options (asked and resolved), cache key, versions, dump files and
                            the timesteps used, field parameters, timings
    ring_profile.png        paper Fig. 4          section_map.png   paper Fig. 2
    ring.vtu  section.vtu   particles_last.vtu (the last full frame of the run)

Cache: the key hashes the resolved options, the run id, the dump files (names, sizes, mtimes)
and the drumlig version; when ``options.json`` holds the same key the results are read back
from these files instead of recomputed (``force=True`` recomputes).

Many runs
---------
:func:`analyse_runs` screens every run folder under a root (a run still running or recorded as
failed, or whose ring dumps do not cover one revolution after the skip, is listed as skipped
with the reason), analyses the rest in a process pool, and writes ``<root>/summary.csv``,
``<root>/bed_behaviour.png`` (paper Fig. 3) and, under ``<root>/figures/``, the comparison
figures the runs allow: ring profiles across Fr, beta and Rd/Rp (Figs. 5, 7, 9, 10; speed and
packing), zone peaks against Fr and beta (Figs. 6, 8) and the Appendix-A panel of section
maps. A figure is left out when fewer than two runs qualify for it.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np
import pandas as pd

from . import __version__
from .dump import FrameIndex, list_frames, read_frame
from .errors import AnalysisError, ConfigError, DrumligError, DumpError, RunFolderError
from .files import plain
from .fields.ring import PACKING_METHODS, RING_PACKING_METHOD, RingAverage, RingField, free_fall_speed
from .fields.section import SectionField
from .fields.voxel import DEFAULT_VOXEL_FRACTION
from .regime import RegimeCall, RegimeOptions, ZoneMetrics, ZoneOptions, classify, summary_record, zone_metrics
from .workspace import RunRecord, find_runs

__all__ = [
    "ANALYSIS_DIR",
    "AnalysisOptions",
    "RunAnalysis",
    "analyse_run",
    "analyse_runs",
    "cache_key",
    "screen_run",
]

#: Folder of a run's results.
ANALYSIS_DIR = "analysis"
#: Result files of one run, by role.
FILES = {
    "profile": "ring_profile.csv",
    "per_revolution": "ring_per_revolution.csv",
    "zones": "zones.json",
    "regime": "regime.json",
    "section": "section.csv",
    "repose": "repose.json",
    "options": "options.json",
    "profile_png": "ring_profile.png",
    "section_png": "section_map.png",
    "ring_vtu": "ring.vtu",
    "section_vtu": "section.vtu",
    "particles_vtu": "particles_last.vtu",
}
SUMMARY_FILE = "summary.csv"
BED_BEHAVIOUR_FILE = "bed_behaviour.png"
FIGURES_DIR = "figures"

#: Fraction of the expected frames a revolution must hold to count as complete.
MIN_FRAME_FRACTION = 0.5
_TIME_SNAP = 1e-9  # fraction of a period, as in drumlig.fields.ring
_SECTION_MIN_COUNT = 0.25  # mean centres per cell and frame below which the map leaves a cell out

Progress = Callable[[int, int], None]


# ----------------------------------------------------------------------------------------
# options
# ----------------------------------------------------------------------------------------


def _opt_positive(value: Any, name: str, unit: str = "m") -> None:
    if value is None:
        return
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
        raise ConfigError(f"{name} must be a positive length in {unit}, got {value!r}")


#: Default of :attr:`AnalysisOptions.packing_every` (see docs/analysis.md for its measured cost).
PACKING_EVERY = 1


@dataclass(frozen=True)
class AnalysisOptions:
    """Every choice of an analysis; recorded (asked and resolved) beside every result.

    Attributes
    ----------
    voxel_size : float or None
        Voxel edge for the ring packing, m. None: ``DEFAULT_VOXEL_FRACTION`` (0.2) times the
        run's mean particle radius (0.8 mm for 4 mm beads).
    packing_every : int
        Voxel packing on every k-th ring frame of a revolution only (velocities use every
        frame). Its cost per ring frame and share of an analysis: docs/analysis.md.
    packing_method : str
        How the ring's packing is computed, one of ``drumlig.fields.ring.PACKING_METHODS``:
        ``polar`` (the default: z-chords integrated across the ring along rays), ``chords``
        (z-chords on square columns) or ``voxels`` (3D voxels), all at ``voxel_size``.
    revolutions : int or None
        Most complete revolutions to average, the first ones after the skip (None: all).
    skip : float or None
        Transient revolutions skipped from rotation start (None: the run's
        ``numerics.transient_revolutions``).
    ring_width : float or None
        Radial width of the ring of interest, m (None: one mean diameter, 2 r_mean).
    n_bins : int
        Angular bins around the pipe (20: bins of 18 degrees).
    end_band : float
        Axial band left out next to each end of the drum, m (0: the whole length).
    section_cell : float or None
        Cell edge of the cross-section map, m (None: one mean diameter).
    section_solid : {"column", "voxel"}
        How the section map counts solid (see :mod:`drumlig.fields.section`).
    regime : RegimeOptions
        Regime thresholds; its ``zones`` (:class:`~drumlig.regime.ZoneOptions`) define the zones.
    """

    voxel_size: float | None = None
    packing_every: int = PACKING_EVERY
    packing_method: str = RING_PACKING_METHOD
    revolutions: int | None = None
    skip: float | None = None
    ring_width: float | None = None
    n_bins: int = 20
    end_band: float = 0.0
    section_cell: float | None = None
    section_solid: str = "column"
    regime: RegimeOptions = field(default_factory=RegimeOptions)

    def __post_init__(self) -> None:
        _opt_positive(self.voxel_size, "voxel_size")
        if not (isinstance(self.packing_every, int) and self.packing_every >= 1):
            raise ConfigError(f"packing_every must be an integer >= 1, got {self.packing_every!r}")
        if self.packing_method not in PACKING_METHODS:
            raise ConfigError(f"packing_method must be one of {', '.join(PACKING_METHODS)}, got {self.packing_method!r}")
        _opt_positive(self.ring_width, "ring_width")
        _opt_positive(self.section_cell, "section_cell")
        r = self.revolutions
        if r is not None and (isinstance(r, bool) or not isinstance(r, (int, np.integer)) or r < 1):
            raise ConfigError(f"revolutions must be a whole number >= 1 (or None: all), got {r!r}")
        s = self.skip
        if s is not None and (isinstance(s, bool) or not isinstance(s, (int, float))
                              or not (math.isfinite(s) and s >= 0)):
            raise ConfigError(f"skip must be a number of revolutions >= 0 (or None: the run's), got {s!r}")
        n = self.n_bins
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ConfigError(f"n_bins must be a whole number >= 1, got {n!r}")
        e = self.end_band
        if isinstance(e, bool) or not isinstance(e, (int, float)) or not (math.isfinite(e) and e >= 0):
            raise ConfigError(f"end_band must be a length >= 0 in m, got {e!r}")
        if self.section_solid not in ("column", "voxel"):
            raise ConfigError(f"section_solid must be 'column' or 'voxel', got {self.section_solid!r}")
        if not isinstance(self.regime, RegimeOptions):
            raise ConfigError(f"regime must be a RegimeOptions, got {type(self.regime).__name__}")

    @property
    def zones(self) -> ZoneOptions:
        """The zone thresholds (those of ``regime``)."""
        return self.regime.zones

    def as_dict(self) -> dict[str, Any]:
        """Plain dict of every option (None = the run's default)."""
        d = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "regime"}
        d["regime"] = self.regime.as_dict()
        return d

    def resolve(self, record: RunRecord) -> dict[str, Any]:
        """The options with every default replaced by the run's value (lengths in m).

        Raises
        ------
        ConfigError
            The ring would reach beyond the ring dumps, or the end bands leave no length.
        """
        d = record.derived
        r_mean = float(d["radius_mean"])
        r_max = float(max(d["class_radii"]))
        rp = float(d["pipe_radius"])
        width = self.ring_width if self.ring_width is not None else float(d["ring_outer"]) - float(d["ring_inner"])
        reach = float(d["ring_dump_outer"]) - rp - r_max
        if width > reach + 1e-12:
            raise ConfigError(
                f"ring_width {width:g} m reaches beyond the ring dumps (they hold particles up to "
                f"{float(d['ring_dump_outer']):g} m from the axis): at most {reach:g} m"
            )
        z0, z1 = (float(v) for v in d["z_range"])
        zr = (z0 + self.end_band, z1 - self.end_band)
        if not zr[1] > zr[0]:
            raise ConfigError(f"end_band {self.end_band:g} m leaves no drum length (length {z1 - z0:g} m)")
        skip = self.skip if self.skip is not None else float(record.inputs["numerics"]["transient_revolutions"])
        return {
            "voxel_size": self.voxel_size if self.voxel_size is not None else DEFAULT_VOXEL_FRACTION * r_mean,
            "voxel_size_auto": self.voxel_size is None,
            "packing_every": int(self.packing_every),
            "packing_method": self.packing_method,
            "periodic_z": record.inputs["geometry"].get("ends") == "periodic",
            "revolutions": self.revolutions,
            "skip": float(skip),
            "ring_width": float(width),
            "n_bins": int(self.n_bins),
            "end_band": float(self.end_band),
            "z_range": [zr[0], zr[1]],
            "section_cell": float(self.section_cell if self.section_cell is not None else 2 * r_mean),
            "section_solid": self.section_solid,
            "regime": self.regime.as_dict(),
        }


# ----------------------------------------------------------------------------------------
# result
# ----------------------------------------------------------------------------------------


@dataclass
class RunAnalysis:
    """The results of one run (as written in ``<run>/analysis/``).

    Attributes
    ----------
    run_dir : Path
    options : AnalysisOptions
        As asked; ``record["resolved"]`` holds the values used.
    profile : DataFrame
        Ring profile, one row per bin (columns of :class:`~drumlig.fields.ring.RingAverage`).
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

    @property
    def folder(self) -> Path:
        """``<run>/analysis``."""
        return self.run_dir / ANALYSIS_DIR

    @property
    def files(self) -> dict[str, Path]:
        """Result files by role (see :data:`FILES`)."""
        return {role: self.folder / name for role, name in FILES.items()}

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
                "n_revolutions": self.n_revolutions,
                "n_frames": self.n_frames,
                "voxel_size": self.record["resolved"]["voxel_size"],
            }
        )
        return row


def _num(x: Any) -> float:
    return float(x) if x is not None else math.nan


# ----------------------------------------------------------------------------------------
# frames: which ones, and when
# ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Plan:
    """The frames one analysis reads: ring and full dump entries with their times (s)."""

    ring: tuple[FrameIndex, ...]
    ring_times: tuple[float, ...]
    full: tuple[FrameIndex, ...]
    full_times: tuple[float, ...]
    last_full: FrameIndex | None
    t_start: float
    period: float
    revolutions: tuple[int, ...]
    dropped: tuple[dict[str, Any], ...]
    covered: float


def _frame_times(record: RunRecord, entries: Sequence[FrameIndex]) -> np.ndarray:
    d = record.derived
    steps = np.array([e.timestep for e in entries], dtype=np.int64) - int(d["rotation_start_step"])
    return steps * float(d["dt"])


def _revolution(times: np.ndarray, t_start: float, period: float) -> np.ndarray:
    """Revolution index of each time after ``t_start`` (-1 before), as RingAverage groups them."""
    u = (np.asarray(times, dtype=float) - t_start) / period
    rev = np.floor(u + _TIME_SNAP).astype(np.int64)
    return np.where(u < -_TIME_SNAP, -1, np.maximum(rev, 0))


def _dump_interval(record: RunRecord, times: np.ndarray) -> float:
    """Time between ring frames (s): the median spacing, else the deck's interval."""
    if len(times) >= 2:
        gaps = np.diff(np.unique(times))
        if len(gaps):
            return float(np.median(gaps))
    return float(record.derived["ring_dump_every"]) * float(record.derived["dt"])


def _ring_entries(record: RunRecord) -> list[FrameIndex]:
    pattern = str(record.path / record.output["ring_dumps"])
    try:
        return list_frames(pattern, columns=record.output["dump_columns"])
    except DumpError as exc:
        if "no dump file matches" in str(exc):
            raise AnalysisError(
                f"{record.path}: no ring dumps ({record.output['ring_dumps']}): has the run started?"
            ) from None
        raise


def _complete_revolutions(record: RunRecord, times: np.ndarray, t_start: float) -> tuple[list[int], list[dict], float]:
    """(complete revolution indices, dropped revolutions with reasons, revolutions covered)."""
    period = float(record.derived["period"])
    step = _dump_interval(record, times)
    last = float(times.max()) if len(times) else -math.inf
    covered = max(0.0, (last + step - t_start) / period)
    n_cover = int(math.floor(covered + 1e-6)) if math.isfinite(covered) else 0
    revs = _revolution(times, t_start, period)
    expected = period / step
    keep, dropped = [], []
    for k in range(n_cover):
        n = int(np.sum(revs == k))
        if n >= MIN_FRAME_FRACTION * expected:
            keep.append(k)
        else:
            dropped.append({"rev": k, "frames": n, "expected": expected, "reason": "too few ring frames"})
    return keep, dropped, covered


def _plan(record: RunRecord, resolved: dict[str, Any]) -> _Plan:
    """Choose the frames of the analysis. Raises AnalysisError without one complete revolution."""
    period = float(record.derived["period"])
    t_start = resolved["skip"] * period
    ring = _ring_entries(record)
    times = _frame_times(record, ring)
    keep, dropped, covered = _complete_revolutions(record, times, t_start)
    if not keep:
        raise AnalysisError(
            f"{record.path}: the ring dumps cover {covered:.2f} revolution(s) after a skip of "
            f"{resolved['skip']:g}; at least one complete revolution is needed"
        )
    if resolved["revolutions"] is not None:
        keep = keep[: resolved["revolutions"]]
    revs = _revolution(times, t_start, period)
    sel = np.isin(revs, keep)
    window = (t_start + keep[0] * period, t_start + (keep[-1] + 1) * period)
    full = _full_entries(record)
    ftimes = _frame_times(record, full)
    fsel = _in_window(ftimes, window, period) & np.isin(_revolution(ftimes, t_start, period), keep)
    if not np.any(fsel):
        raise AnalysisError(f"{record.path}: no full dump inside the analysed revolutions {keep}")
    return _Plan(
        ring=tuple(e for e, s in zip(ring, sel) if s),
        ring_times=tuple(float(t) for t in times[sel]),
        full=tuple(e for e, s in zip(full, fsel) if s),
        full_times=tuple(float(t) for t in ftimes[fsel]),
        last_full=full[-1] if full else None,
        t_start=t_start,
        period=period,
        revolutions=tuple(keep),
        dropped=tuple(dropped),
        covered=covered,
    )


def _full_entries(record: RunRecord) -> list[FrameIndex]:
    pattern = str(record.path / record.output["full_dumps"])
    try:
        return list_frames(pattern, columns=record.output["dump_columns"])
    except DumpError as exc:
        if "no dump file matches" in str(exc):
            raise AnalysisError(f"{record.path}: no full dumps ({record.output['full_dumps']})") from None
        raise


def _in_window(times: np.ndarray, window: tuple[float, float], period: float) -> np.ndarray:
    tol = _TIME_SNAP * period
    return (times >= window[0] - tol) & (times < window[1] - tol)


# ----------------------------------------------------------------------------------------
# the two passes over the frames
# ----------------------------------------------------------------------------------------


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

    def __init__(self, record: RunRecord, resolved: dict[str, Any], plan: _Plan):
        d = record.derived
        field_ = RingField(
            float(d["pipe_radius"]),
            resolved["ring_width"],
            tuple(resolved["z_range"]),
            resolved["n_bins"],
            resolved["voxel_size"],
            speed_scale=free_fall_speed(float(record.inputs["geometry"]["drum_radius"])),
            periodic_z=tuple(d["z_range"]) if resolved["periodic_z"] else None,
            packing_method=resolved["packing_method"],
        )
        self.average = RingAverage(field_, float(d["omega"]), plan.t_start, period=plan.period,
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


def _run_pass(
    p: _FramePass, entries: Sequence[FrameIndex], times: Sequence[float], columns, tick: Callable[[], None]
) -> float:
    """Drive one pass over the frames; returns the seconds spent reading them."""
    p.prepare()
    reading = 0.0
    for entry, t in zip(entries, times):
        t0 = time.perf_counter()
        frame = read_frame(entry, columns)
        reading += time.perf_counter() - t0
        p.single_frame(t, frame)
        tick()
    p.conclude()
    return reading


# ----------------------------------------------------------------------------------------
# cache
# ----------------------------------------------------------------------------------------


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
    rec = _read_json(folder / FILES["options"])
    if not isinstance(rec, dict) or rec.get("key") != key:
        return None
    if not all((folder / name).is_file() for name in FILES.values()):
        return None
    try:
        regime = _read_json(folder / FILES["regime"])
        call = None
        if regime.get("regime") is not None:
            call = RegimeCall(regime["regime"], regime["rule"], regime["reason"], regime["evidence"],
                              regime["thresholds"])
        return RunAnalysis(
            run_dir=run_dir,
            options=options,
            profile=pd.read_csv(folder / FILES["profile"]),
            per_revolution=pd.read_csv(folder / FILES["per_revolution"]),
            zones=_zones_from_dict(_read_json(folder / FILES["zones"])),
            regime=call,
            regime_error=None if call is not None else regime.get("reason"),
            section=pd.read_csv(folder / FILES["section"]),
            repose=_read_json(folder / FILES["repose"]),
            record=rec,
            from_cache=True,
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


# ----------------------------------------------------------------------------------------
# one run
# ----------------------------------------------------------------------------------------


def analyse_run(
    run_dir: str | Path,
    options: AnalysisOptions | None = None,
    progress: Progress | None = None,
    *,
    force: bool = False,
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
    _recover(run_dir / ANALYSIS_DIR)
    resolved = opts.resolve(record)
    dumps = _dump_files(record)
    key = cache_key(record, resolved, dumps)
    if not force:
        hit = _cached(run_dir, opts, key)
        if hit is not None:
            return hit
    plan = _plan(record, resolved)
    result, last_frame = _compute(record, opts, resolved, plan, progress)
    result.record = _options_record(record, opts, resolved, plan, key, dumps, result.record)
    _publish_results(result, record, resolved, last_frame)
    return result


def _compute(record: RunRecord, opts: AnalysisOptions, resolved: dict[str, Any], plan: _Plan, progress: Progress | None):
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
    read_ring = _run_pass(ring, plan.ring, plan.ring_times, columns, tick)
    t1 = time.perf_counter()
    section = _SectionPass(record, resolved)
    read_full = _run_pass(section, plan.full, plan.full_times, columns, tick)
    t2 = time.perf_counter()
    profile, per_rev = ring.average.profile, ring.average.per_revolution
    zones = zone_metrics(profile, opts.zones)
    call, error = _call_regime(profile, per_rev, opts.regime)
    repose = _repose(section.field, float(record.derived["pipe_radius"]))
    last = read_frame(plan.last_full, columns) if plan.last_full is not None else None
    timings = {"ring": t1 - t0, "ring_reading": read_ring, "section": t2 - t1, "section_reading": read_full}
    fields = {"ring": ring.average.params, "section": section.field.params}
    result = RunAnalysis(
        run_dir=record.path, options=opts, profile=profile, per_revolution=per_rev, zones=zones,
        regime=call, regime_error=error, section=section.field.to_dataframe(), repose=repose,
        record={"timings_s": timings, "fields": fields, "n_ignored": ring.average.n_ignored},
    )
    return result, last


def _call_regime(
    profile: pd.DataFrame, per_rev: pd.DataFrame, options: RegimeOptions
) -> tuple[RegimeCall | None, str | None]:
    try:
        return classify(profile, options, per_revolution=per_rev), None
    except AnalysisError as exc:
        return None, str(exc)


def _repose(section: SectionField, pipe_radius: float) -> dict[str, Any]:
    try:
        fit = section.angle_of_repose(pipe_radius)
    except AnalysisError as exc:
        return {"angle": None, "error": str(exc)}
    return {
        "angle": fit.angle, "residual": fit.residual, "slope": fit.slope, "intercept": fit.intercept,
        "bulk": fit.bulk, "threshold": fit.threshold, "x": fit.x, "y_surface": fit.y_surface,
        "n_columns": fit.n_columns, "units": "angle deg (rises towards +x), lengths m",
    }


def _options_record(record, opts, resolved, plan: _Plan, key, dumps, extra) -> dict[str, Any]:
    inputs, d = record.inputs, record.derived
    return plain(
        {
            "key": key,
            "drumlig": __version__,
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "run": {
                "path": str(record.path), "name": record.path.name, "id": record.id,
                "froude": d["froude"], "rpm": d["rpm"], "omega": d["omega"], "period": d["period"],
                "dt": d["dt"], "rotation_start_step": d["rotation_start_step"],
                "beta": inputs["fill"]["beta"], "ratio": inputs["geometry"]["ratio"],
                "config": inputs["geometry"]["config"], "drum_radius": inputs["geometry"]["drum_radius"],
                "pipe_radius": d["pipe_radius"], "drum_length": inputs["geometry"]["drum_length"],
                "versions": {k: v for k, v in record.run.items() if k not in ("name", "id", "created")},
            },
            "options": opts.as_dict(),
            "resolved": resolved,
            "t_start": plan.t_start,
            "revolutions_used": list(plan.revolutions),
            "revolutions_dropped": list(plan.dropped),
            "revolutions_covered": plan.covered,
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


# ----------------------------------------------------------------------------------------
# writing
# ----------------------------------------------------------------------------------------


def _publish_results(result: RunAnalysis, record: RunRecord, resolved: dict[str, Any], last_frame) -> None:
    """Write every result file into a temporary folder, then swap it in for ``analysis/``."""
    t0 = time.perf_counter()
    target = result.folder
    tmp = Path(tempfile.mkdtemp(prefix=f".{ANALYSIS_DIR}.tmp.", dir=record.path))
    try:
        tmp.chmod(0o755)
        _write_tables(tmp, result)
        _write_figures(tmp, result, record)
        _write_vtk(tmp, result, record, resolved, last_frame)
        result.record["timings_s"]["outputs"] = time.perf_counter() - t0
        (tmp / FILES["options"]).write_text(json.dumps(plain(result.record), indent=1, sort_keys=True))
        _swap(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _write_tables(folder: Path, r: RunAnalysis) -> None:
    r.profile.to_csv(folder / FILES["profile"], index=False)
    r.per_revolution.to_csv(folder / FILES["per_revolution"], index=False)
    r.section.to_csv(folder / FILES["section"], index=False)
    (folder / FILES["zones"]).write_text(json.dumps(plain(r.zones.as_dict()), indent=1))
    if r.regime is not None:
        regime = r.regime.as_dict()
    else:
        regime = {"regime": None, "rule": None, "reason": r.regime_error, "evidence": {},
                  "thresholds": r.options.regime.as_dict()}
    (folder / FILES["regime"]).write_text(json.dumps(plain(regime), indent=1))
    (folder / FILES["repose"]).write_text(json.dumps(plain(r.repose), indent=1))


def _title(run: dict[str, Any], call: RegimeCall | None) -> str:
    from .plots import ratio_label

    regime = call.regime if call is not None else "no call"
    return (f"{run['name']}: Fr {run['froude']:.3g}, beta {run['beta']:g}, "
            f"Rd/Rp {ratio_label(run['ratio'])} -- {regime}")


def _write_figures(folder: Path, r: RunAnalysis, record: RunRecord) -> None:
    from . import plots

    run = r.record["run"] if "run" in r.record else {}
    title = _title(run, r.regime)
    ax = plots.plot_ring_profiles(r.profile, zones=r.zones)
    ax.figure.suptitle(title, fontsize="medium")
    plots.save(ax, folder / FILES["profile_png"])
    ax = plots.plot_section_map(r.section, float(record.inputs["geometry"]["drum_radius"]),
                                float(record.derived["pipe_radius"]), min_count=_SECTION_MIN_COUNT, title=title)
    plots.save(ax, folder / FILES["section_png"])


def _write_vtk(folder: Path, r: RunAnalysis, record: RunRecord, resolved: dict[str, Any], last_frame) -> None:
    from . import export

    z0, z1 = resolved["z_range"]
    export.write_ring_vtk(folder / FILES["ring_vtu"], r.profile, float(record.derived["pipe_radius"]),
                          resolved["ring_width"], z1 - z0, z_center=0.5 * (z0 + z1))
    cell = resolved["section_cell"]
    export.write_section_vtk(folder / FILES["section_vtu"], r.section, 0.5 * (z0 + z1), cell_size=(cell, cell))
    if last_frame is not None and last_frame.natoms:
        extra = {k: last_frame[k].astype(np.int64) for k in ("id", "type") if k in last_frame}
        export.write_particles_vtk(folder / FILES["particles_vtu"], last_frame.xyz(), last_frame["radius"],
                                   last_frame.velocity(), extra=extra)


def _swap(tmp: Path, target: Path) -> None:
    """Replace folder ``target`` by ``tmp``: the old one is renamed aside, then removed."""
    old = None
    if target.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old.", dir=target.parent))
        os.replace(target, old / target.name)
    os.replace(tmp, target)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _recover(target: Path) -> None:
    """Put back the previous results if a swap was cut between its two renames."""
    if target.exists():
        return
    olds = sorted(target.parent.glob(f".{target.name}.old.*/{target.name}"), key=lambda p: p.stat().st_mtime)
    if olds:
        os.replace(olds[-1], target)


def _write_csv_atomic(df: pd.DataFrame, path: Path) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            df.to_csv(fh, index=False)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


# ----------------------------------------------------------------------------------------
# many runs
# ----------------------------------------------------------------------------------------


def screen_run(run_dir: str | Path, options: AnalysisOptions | None = None) -> str | None:
    """Why a run folder cannot be analysed yet, or None if it can.

    A run is analysable when it is not running or recorded as failed and its ring dumps cover
    at least one complete revolution after the skip (see the module docstring). Never raises
    for a run's state; a broken scene.toml is a reason too.
    """
    from .runner import run_state

    opts = options if options is not None else AnalysisOptions()
    try:
        record = RunRecord.load(run_dir)
        state = run_state(run_dir)
        if state.state == "running":
            return "still running" + (f" ({state.reason})" if state.reason else "")
        if state.state == "failed":
            return "run failed" + (f": {state.reason}" if state.reason else "")
        resolved = opts.resolve(record)
        _plan(record, resolved)
    except DrumligError as exc:
        return str(exc)
    except (KeyError, TypeError, ValueError, OSError) as exc:
        return f"unreadable run folder ({type(exc).__name__}: {exc})"
    return None


def _analyse_one(run_dir: str, options: AnalysisOptions, force: bool) -> RunAnalysis:
    """Process-pool worker: one run (top level so that it pickles)."""
    return analyse_run(run_dir, options, force=force)


def _skipped_row(run_dir: Path, status: str, reason: str) -> dict[str, Any]:
    row: dict[str, Any] = {"run": run_dir.name, "path": str(run_dir), "status": status, "reason": reason}
    try:
        rec = RunRecord.load(run_dir)
        row.update({"id": rec.id, "froude": rec.derived.get("froude"), "rpm": rec.derived.get("rpm"),
                    "beta": rec.inputs["fill"]["beta"], "ratio": rec.inputs["geometry"]["ratio"],
                    "config": rec.inputs["geometry"]["config"]})
    except (DrumligError, KeyError, TypeError, ValueError, OSError):
        pass
    return row


#: Column order of ``summary.csv`` (more columns may follow).
SUMMARY_COLUMNS = [
    "run", "froude", "rpm", "beta", "ratio", "config", "regime", "zone1_peak", "zone1_angle",
    "zone2_peak", "zone2_angle", "zone3_extent", "under_share", "F_over", "F_under",
    "depleted_top_back_deg", "depleted_total_deg", "rev_agreement", "n_revolutions", "status", "reason",
]


def analyse_runs(
    root: str | Path,
    options: AnalysisOptions | None = None,
    jobs: int | None = None,
    progress: Progress | None = None,
    *,
    force: bool = False,
) -> pd.DataFrame:
    """Analyse every run folder under ``root``; write the summary table and the study figures.

    Parameters
    ----------
    root : str or Path
        A folder of run folders (or one run folder).
    options : AnalysisOptions, optional
        Applied to every run (``skip`` None: each run's own transient).
    jobs : int, optional
        Worker processes (default: the number of cores; 1 analyses in this process).
    progress : callable(done, total), optional
        Called as runs finish (skipped runs count as done when screened).
    force : bool
        Recompute every run instead of using its cached results.

    Returns
    -------
    DataFrame
        One row per run (columns :data:`SUMMARY_COLUMNS` first), also written to
        ``<root>/summary.csv``; ``status`` is analysed, cached, skipped or failed, with the
        ``reason``. ``df.attrs["figures"]`` lists the figure files written.

    Raises
    ------
    RunFolderError
        ``root`` is neither a run folder nor a folder of runs, or holds no run folder.
    """
    root = Path(root)
    opts = options if options is not None else AnalysisOptions()
    runs = find_runs(root)
    if not runs:
        raise RunFolderError(f"{str(root)!r} holds no run folder (no */scene.toml)")
    jobs = _jobs(jobs)
    rows: dict[Path, dict[str, Any]] = {}
    todo = []
    for run in runs:
        reason = screen_run(run, opts)
        if reason is None:
            todo.append(run)
        else:
            rows[run] = _skipped_row(run, "skipped", reason)
    done = [len(rows)]

    def report() -> None:
        if progress is not None:
            progress(done[0], len(runs))

    report()
    results: dict[Path, RunAnalysis] = {}
    for run, outcome in _execute(todo, opts, force, jobs):
        if isinstance(outcome, RunAnalysis):
            results[run] = outcome
            rows[run] = outcome.summary()
        else:
            rows[run] = _skipped_row(run, "failed", outcome)
        done[0] += 1
        report()
    table = _summary_table([rows[r] for r in runs])
    _write_csv_atomic(table, root / SUMMARY_FILE)
    table.attrs["figures"] = [str(p) for p in study_figures(root, table, [results[r] for r in runs if r in results])]
    return table


def _jobs(jobs: int | None) -> int:
    if jobs is None:
        return max(1, os.cpu_count() or 1)
    if isinstance(jobs, bool) or not isinstance(jobs, (int, np.integer)) or jobs < 1:
        raise ConfigError(f"jobs must be a whole number >= 1, got {jobs!r}")
    return int(jobs)


def _execute(
    runs: list[Path], opts: AnalysisOptions, force: bool, jobs: int
) -> Iterable[tuple[Path, RunAnalysis | str]]:
    """Yield (run, RunAnalysis or the error message) as runs finish."""
    if jobs == 1 or len(runs) <= 1:
        for run in runs:
            try:
                yield run, analyse_run(run, opts, force=force)
            except DrumligError as exc:
                yield run, str(exc)
        return
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")  # no fork of a process that may run threads (tqdm)
    with ProcessPoolExecutor(max_workers=min(jobs, len(runs)), mp_context=ctx) as pool:
        futures = {pool.submit(_analyse_one, str(run), opts, force): run for run in runs}
        for fut in as_completed(futures):
            try:
                yield futures[fut], fut.result()
            except DrumligError as exc:
                yield futures[fut], str(exc)


def _summary_table(rows: list[dict[str, Any]]) -> pd.DataFrame:
    df = pd.DataFrame(rows)
    for col in SUMMARY_COLUMNS:
        if col not in df.columns:
            df[col] = np.nan if col not in ("regime", "status", "reason", "config", "run") else None
    rest = [c for c in df.columns if c not in SUMMARY_COLUMNS]
    return df[SUMMARY_COLUMNS + rest]


# ----------------------------------------------------------------------------------------
# study figures
# ----------------------------------------------------------------------------------------


def _key(x: Any) -> float:
    """A control parameter rounded for grouping (6 significant digits)."""
    return float(f"{float(x):.6g}")


def _tag(x: float) -> str:
    return f"{x:.3g}"


def study_figures(root: Path, table: pd.DataFrame, results: Sequence[RunAnalysis]) -> list[Path]:
    """Write the bed-behaviour diagram and the comparison figures the runs allow.

    Figures go to ``<root>/figures/`` (replaced whole) and ``<root>/bed_behaviour.png``; a
    figure needing two runs is left out when fewer qualify. Returns the files written.
    """
    from . import plots

    written: list[Path] = []
    analysed = table[table["status"].isin(["analysed", "cached"])]
    bed = root / BED_BEHAVIOUR_FILE
    if len(analysed) >= 2:
        ax = plots.plot_bed_behaviour(analysed)
        written.append(plots.save(ax, bed))
    elif bed.exists():
        bed.unlink()
    tmp = Path(tempfile.mkdtemp(prefix=f".{FIGURES_DIR}.tmp.", dir=root))
    try:
        tmp.chmod(0o755)
        names = _profile_figures(tmp, results) + _trend_figures(tmp, analysed) + _section_panels(tmp, results)
        _swap(tmp, root / FIGURES_DIR)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return written + [root / FIGURES_DIR / n for n in names]


def _params(r: RunAnalysis) -> dict[str, float]:
    run = r.record["run"]
    return {"froude": _key(run["froude"]), "beta": _key(run["beta"]), "ratio": _key(run["ratio"]),
            "drum_radius": _key(run["drum_radius"])}


_ACROSS = {
    # vary: (panel by, figure by, legend label)
    "froude": ("beta", "ratio", "Fr={:.3g}"),
    "beta": ("froude", "ratio", "beta={:g}"),
    "ratio": ("beta", "froude", "Rd/Rp={}"),
}
_NAMES = {"froude": "fr", "beta": "b", "ratio": "R"}


def _profile_figures(folder: Path, results: Sequence[RunAnalysis]) -> list[str]:
    """Ring profiles across Fr, beta or Rd/Rp: one file per value of the third parameter, one
    panel column per value of the second, speed on top and packing below (Figs. 5, 7, 9, 10)."""
    names = []
    for vary, (panel, outer, _label) in _ACROSS.items():
        groups: dict[float, dict[float, dict[float, RunAnalysis]]] = {}
        for r in results:
            p = _params(r)
            groups.setdefault(p[outer], {}).setdefault(p[panel], {}).setdefault(p[vary], r)
        for o, panels in sorted(groups.items()):
            panels = {k: v for k, v in sorted(panels.items()) if len(v) >= 2}
            if panels:
                name = f"profiles_vs_{_NAMES[vary]}_{_NAMES[outer]}{_tag(o)}.png"
                _profile_panel(folder / name, vary, panel, outer, o, panels)
                names.append(name)
    return names


def _legend(vary: str, value: float) -> str:
    from .plots import ratio_label

    return _ACROSS[vary][2].format(ratio_label(value) if vary == "ratio" else value)


def _profile_panel(path: Path, vary: str, panel: str, outer: str, o: float, panels: dict) -> None:
    from . import plots

    fig, axs = plots.new_figure((4.2 * len(panels), 6.4), nrows=2, ncols=len(panels), squeeze=False)
    for j, (pv, runs) in enumerate(panels.items()):
        profiles = {_legend(vary, v): r.profile for v, r in sorted(runs.items())}
        for i, quantity in enumerate(("speed_scaled", "packing")):
            ax = plots.plot_profiles_across(profiles, quantity, ax=axs[i, j])
            ax.set_title(f"{_legend(panel, pv)}, {_legend(outer, o)}", fontsize="small")
    plots.save(fig, path)


_TRENDS = {"froude": "beta", "beta": "froude"}  # x: hue


def _trend_figures(folder: Path, analysed: pd.DataFrame) -> list[str]:
    """Zone I/II peaks and zone III extent against Fr (hue beta) and beta (hue Fr), one file per
    Rd/Rp (Figs. 6, 8); drawn when some hue line holds two distinct x values."""
    from . import plots

    names = []
    if analysed.empty:
        return names
    df = analysed.assign(**{c: analysed[c].map(_key) for c in ("froude", "beta", "ratio")})
    for x, hue in _TRENDS.items():
        for ratio, sub in df.groupby("ratio", sort=True):
            if not (sub.groupby(hue)[x].nunique() >= 2).any():
                continue
            fig, axs = plots.new_figure((13.0, 4.0), ncols=3, squeeze=False)
            panels = (("zone1_peak", "zone1_peak_std"), ("zone2_peak", "zone2_peak_std"), ("zone3_extent", None))
            for ax, (y, err) in zip(axs[0], panels):
                plots.plot_zone_trend(sub, x=x, y=y, hue=hue, ax=ax, yerr=err if err in sub.columns else None)
            fig.suptitle(f"Rd/Rp {plots.ratio_label(ratio)}", fontsize="medium")
            name = f"zone_peaks_vs_{_NAMES[x]}_R{_tag(ratio)}.png"
            plots.save(fig, folder / name)
            names.append(name)
    return names


def _section_panels(folder: Path, results: Sequence[RunAnalysis]) -> list[str]:
    """Appendix-A panels: section maps across (beta, Rd/Rp), one file per Fr (and drum radius)."""
    from . import plots

    groups: dict[tuple[float, float], dict[tuple[float, float], RunAnalysis]] = {}
    for r in results:
        p = _params(r)
        groups.setdefault((p["froude"], p["drum_radius"]), {}).setdefault((p["beta"], p["ratio"]), r)
    names = []
    for (fr, rd), maps in sorted(groups.items()):
        if len(maps) < 2:
            continue
        fig = plots.plot_section_panel({k: r.section for k, r in maps.items()}, rd, min_count=_SECTION_MIN_COUNT)
        fig.suptitle(f"Fr {fr:.3g}", fontsize="medium")
        name = f"section_maps_fr{_tag(fr)}" + (f"_Rd{_tag(rd)}" if len({k[1] for k in groups}) > 1 else "") + ".png"
        plots.save(fig, folder / name)
        names.append(name)
    return names
