"""The options of an analysis: what the user asks, and what each run resolves them to."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from drumlig.analyse.fields.ring import PACKING_METHODS, RING_PACKING_METHOD
from drumlig.analyse.fields.voxel import DEFAULT_VOXEL_FRACTION
from drumlig.analyse.layer import LayerOptions
from drumlig.analyse.surface import OUTLINE_THRESHOLD
from drumlig.analyse.regions import CORE_SPEED_FRACTION
from drumlig.analyse.regime import RegimeOptions, ZoneOptions
from drumlig.analyse.renewal import RenewalOptions
from drumlig.errors import ConfigError
from drumlig.render.record import RunRecord


def _open_fraction(value: Any, name: str, what: str) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value < 1:
        raise ConfigError(f"{name} must lie strictly between 0 and 1 ({what}), got {value!r}")


def _opt_positive(value: Any, name: str, unit: str = "m") -> None:
    if value is None:
        return
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
        raise ConfigError(f"{name} must be a positive length in {unit}, got {value!r}")


#: Default of :attr:`AnalysisOptions.packing_every` (see docs/analysis.md for its measured cost).
PACKING_EVERY = 1
#: Mean centres per cell and frame below which the section map leaves a cell out.
SECTION_MIN_COUNT = 0.25
#: Default of :attr:`AnalysisOptions.repose_wall_clearance`, in section cells: a cut cell at the
#: wall holds less solid, so a surface the wall bounds is found within one cell of it.
REPOSE_WALL_CLEARANCE = 1.0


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
        How the ring's packing is computed, one of ``drumlig.analyse.fields.ring.PACKING_METHODS``:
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
        How the section map counts solid (see :mod:`drumlig.analyse.fields.section`).
    repose_wall_clearance : float
        The free surface of the angle-of-repose fit is not read in a column where it lies less
        than this many section cells below the drum's wall (the bed resting against the wall;
        :meth:`~drumlig.analyse.fields.section.SectionField.angle_of_repose`).
    regime : RegimeOptions
        Regime thresholds; its ``zones`` (:class:`~drumlig.analyse.regime.ZoneOptions`) define the zones.
    allow_gaps : bool
        Analyse a run whose planned ring or full frames are not all there (a run cut short, a
        full disk); by default such a run is refused, naming the missing timesteps
        (:func:`drumlig.analyse.frames.frame_gaps`). Revolutions left with too few frames are
        then dropped as usual.
    skip_bad_frames : bool
        Skip (and count, in ``options.json``) frames that fail the check on read (non-finite
        values, centres outside the box, radii outside the size classes, duplicated ids)
        instead of stopping with an error naming the file and frame.
    renewal : RenewalOptions
        Material values of the contact-renewal heat transfer estimate
        (:mod:`drumlig.analyse.renewal`; bead density: the scene's unless set).
    layer : LayerOptions
        Where and how the flowing layer is read off the section map
        (:mod:`drumlig.analyse.layer`; the ``layer_*`` summary columns).
    outline_threshold : float
        The outline of the flow, the free surface at this fraction of the bulk solid fraction
        (:func:`drumlig.analyse.surface.outline_of_map`; the ``outline_*`` summary columns), beside
        the repose fit's surface at half the bulk. Read off the stored section map, so, like
        ``layer``, it keys no cache.
    central_speed_fraction : float
        The speed limit of the bed's central zone (the slow eye) and of the drum's plug, a
        fraction of the wall's speed omega Rd (:mod:`drumlig.analyse.regions`; the ``central_*``
        summary columns), in (0, 1). The material is read at ``outline_threshold``. Read off the
        stored map: it keys no cache.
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
    repose_wall_clearance: float = REPOSE_WALL_CLEARANCE
    regime: RegimeOptions = field(default_factory=RegimeOptions)
    allow_gaps: bool = False
    skip_bad_frames: bool = False
    renewal: RenewalOptions = field(default_factory=RenewalOptions)
    layer: LayerOptions = field(default_factory=LayerOptions)
    outline_threshold: float = OUTLINE_THRESHOLD
    central_speed_fraction: float = CORE_SPEED_FRACTION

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
        w = self.repose_wall_clearance
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not (math.isfinite(w) and w >= 0):
            raise ConfigError(f"repose_wall_clearance must be a number of section cells >= 0, got {w!r}")
        if self.section_solid not in ("column", "voxel"):
            raise ConfigError(f"section_solid must be 'column' or 'voxel', got {self.section_solid!r}")
        for name in ("allow_gaps", "skip_bad_frames"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"{name} must be True or False, got {getattr(self, name)!r}")
        if not isinstance(self.regime, RegimeOptions):
            raise ConfigError(f"regime must be a RegimeOptions, got {type(self.regime).__name__}")
        if not isinstance(self.renewal, RenewalOptions):
            raise ConfigError(f"renewal must be a RenewalOptions, got {type(self.renewal).__name__}")
        if not isinstance(self.layer, LayerOptions):
            raise ConfigError(f"layer must be a LayerOptions, got {type(self.layer).__name__}")
        _open_fraction(self.outline_threshold, "outline_threshold", "a fraction of the bulk solid fraction")
        _open_fraction(self.central_speed_fraction, "central_speed_fraction", "a fraction of omega Rd")

    @property
    def zones(self) -> ZoneOptions:
        """The zone thresholds (those of ``regime``)."""
        return self.regime.zones

    def as_dict(self) -> dict[str, Any]:
        """Plain dict of every option (None = the run's default)."""
        d = {k: getattr(self, k) for k in self.__dataclass_fields__ if k not in ("regime", "renewal", "layer")}
        d["regime"] = self.regime.as_dict()
        d["renewal"] = self.renewal.as_dict()
        d["layer"] = self.layer.as_dict()
        return d

    def resolve(self, record: RunRecord) -> dict[str, Any]:
        """The options with every default replaced by the run's value (lengths in m).

        Raises
        ------
        ConfigError
            The ring would reach beyond the ring dumps, or the end bands leave no length.
        """
        d = record.derived
        r_mean = float(d.radius_mean)
        r_max = float(max(d.class_radii))
        rp = float(d.pipe_radius)
        width = self.ring_width if self.ring_width is not None else float(d.ring_outer) - float(d.ring_inner)
        reach = float(d.ring_dump_outer) - rp - r_max
        if width > reach + 1e-12:
            raise ConfigError(
                f"ring_width {width:g} m reaches beyond the ring dumps (they hold particles up to "
                f"{float(d.ring_dump_outer):g} m from the axis): at most {reach:g} m"
            )
        z0, z1 = (float(v) for v in d.z_range)
        zr = (z0 + self.end_band, z1 - self.end_band)
        if not zr[1] > zr[0]:
            raise ConfigError(f"end_band {self.end_band:g} m leaves no drum length (length {z1 - z0:g} m)")
        skip = self.skip if self.skip is not None else float(record.inputs["numerics"]["transient_revolutions"])
        # only when set: the cache keys of default analyses stay as they were
        tolerance = {k: True for k in ("allow_gaps", "skip_bad_frames") if getattr(self, k)}
        # no layer, outline or central zone here: they are read off the cached section map, so their options key
        # no cache (analyse_run records them in options.json, also on a cache hit)
        return {
            **tolerance,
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
            "repose_wall_clearance": float(self.repose_wall_clearance),
            "regime": self.regime.as_dict(),
            "renewal": self.renewal.resolve(float(record.inputs["particles"]["material"]["density"]),
                                            record.scene.heat),
        }
