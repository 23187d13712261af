"""Binned (x, y) map of the whole drum cross-section, averaged over frames; angle of repose.

Frame and angles follow ``docs/conventions.md``: drum axis z, gravity -y, the drum turns counter-clockwise
seen from +z, so the bed is lifted on the +x side.

The grid is square, ``cell_size`` wide, centred on the drum axis and covering ``[-Rd, Rd]^2``
(``ceil(2 Rd / cell_size)`` cells per axis, so it may overhang the drum by less than a cell).
Particles whose centres lie in ``[zlo, zhi)`` are binned by centre for ``count``, ``vx``, ``vy``
and ``speed`` (mean |v|). The solid fraction of a cell is the solid volume in the cell's prism
``cell x cell x [zlo, zhi)`` over that prism's geometric volume, so cells cut by the drum wall or
the pipe read low by the part of them that cannot hold grains. Two ways to count the solid,
named by ``solid``. They are not the ring's packing methods (``polar``, ``chords``,
``voxels`` of :mod:`drumlig.analyse.fields.packing`) and keep their own names, ``column`` and
``voxel``, because those names are recorded in ``analysis/options.json`` and in the analysis
cache key:

* ``solid="column"`` (default, fast): a per-particle volume-in-cell approximation, with no
  lattice and no overlap merging (not the ``chords`` method's square columns). Each sphere
  whose centre is in ``[zlo, zhi)`` spreads its exact volume over the cells under it, in
  proportion to its chord length ``2 sqrt(r^2 - d^2)`` sampled on a fixed ``stencil x stencil``
  grid over its projected disc. Exact per sphere in total; its split between cells is a quadrature
  (stencil 6: a few 1e-3 of a sphere's volume). Spheres crossing ``zlo``/``zhi`` are counted
  whole on the side of their centre (unbiased for a uniform bed; exact when the range is the drum
  length, where no sphere crosses the end plates).
* ``solid="voxel"``: :func:`drumlig.analyse.fields.voxel.sphere_volume_in_bins` on the cells as
  prism bins, which with its default ``prism_method`` is the ``chords`` method (overlaps
  counted once, cut at ``zlo``/``zhi`` exactly); about 20x slower.

Averaging over frames: ``count`` and ``solid_fraction`` are means per frame; ``vx``, ``vy``,
``speed`` are count-weighted (mean over every particle-frame sample in the cell), NaN where no
particle was ever seen.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from drumlig.analyse.fields.base import (
    Accumulator,
    axial_range,
    frame_arrays,
    positive,
    positive_int,
    result,
)
from drumlig.analyse.fields.spheres import default_voxel_size
from drumlig.analyse.fields.voxel import sphere_volume_in_bins
from drumlig.errors import AnalysisError, ConfigError

__all__ = ["ReposeFit", "SectionField", "fit_free_surface", "solid_fraction_grid"]

#: The values of ``SectionField(solid=...)`` (recorded in options.json and the cache key).
SECTION_SOLIDS: tuple[str, ...] = ("column", "voxel")


@dataclass(frozen=True)
class ReposeFit:
    """Dynamic angle of repose from a straight-line fit ``y = slope * x + intercept`` (m).

    ``angle`` (degrees) is ``atan(slope)``: positive when the surface rises towards +x (the lifted
    side). ``residual`` is the rms distance (m, along y) of the surface points from the line.
    ``x``/``y_surface`` are the points fitted; ``bulk`` the bulk solid fraction and ``threshold``
    the solid fraction at which the surface was placed; ``x_wall``/``y_wall`` the columns left
    out because the bed there reaches the drum's wall, and the heights found in them.
    """

    angle: float
    residual: float
    slope: float
    intercept: float
    x: np.ndarray
    y_surface: np.ndarray
    bulk: float
    threshold: float
    x_wall: np.ndarray = field(default_factory=lambda: np.zeros(0))
    y_wall: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def wall_columns(self) -> int:
        return int(self.x_wall.size)

    def as_dict(self) -> dict:
        """The fit as ``repose.json`` holds it (arrays as arrays; ``threshold`` is the level)."""
        return {"angle": self.angle, "residual": self.residual, "slope": self.slope, "intercept": self.intercept,
                "bulk": self.bulk, "threshold": self.threshold, "x": self.x, "y_surface": self.y_surface,
                "n_columns": self.n_columns, "wall_columns": self.wall_columns,
                "x_wall": self.x_wall, "y_wall": self.y_wall}

    @property
    def n_columns(self) -> int:
        return int(self.x.size)


class SectionField(Accumulator):
    """Time-averaged map of the drum cross-section: velocity, count and solid fraction per cell.

    Parameters
    ----------
    drum_radius : float
        Drum inner radius Rd (m).
    cell_size : float
        Edge of a square cell (m).
    length_range : (zlo, zhi)
        Axial slice averaged over (m), half-open.
    t_start : float, optional
        Frames with ``time < t_start`` (s) are ignored by :meth:`accumulate` (None: keep all).
    solid : {"column", "voxel"}
        How the solid volume per cell is counted (module docstring): ``column``, a
        per-particle volume-in-cell approximation; ``voxel``, the lattice count of
        :func:`~drumlig.analyse.fields.voxel.sphere_volume_in_bins`. Not the ring's packing
        method names: these two are recorded in options.json and in the analysis cache key.
    voxel_size : float, optional
        Lattice step (m) for ``solid="voxel"`` (None: 0.2 times the mean radius).
    stencil : int
        Sub-points per axis of a sphere's projected disc for ``solid="column"``.

    Attributes
    ----------
    count : (n_cells, n_cells) float array
        Mean number of particle centres per cell and frame, indexed ``[ix, iy]``.
    vx, vy, speed : (n_cells, n_cells) float arrays
        Count-weighted mean velocity components and |v| per cell, m/s; NaN where no particle
        was seen.
    solid_fraction : (n_cells, n_cells) float array
        Mean solid volume per frame over the cell's prism volume :attr:`cell_volume`.
    n_frames : int
        Frames averaged.

    Each is available after :meth:`conclude`, else :class:`~drumlig.errors.NotComputedError`.

    Notes
    -----
    Use :meth:`prepare`, :meth:`accumulate` ``(time, positions, velocities, radii)`` (or
    :meth:`accumulate_frame`) per frame, :meth:`conclude`; or :meth:`run` over frames, or
    :meth:`compute` ``(positions, velocities, radii)`` for one frame.
    """

    def __init__(
        self,
        drum_radius: float,
        cell_size: float,
        length_range: tuple[float, float],
        *,
        t_start: float | None = None,
        solid: str = "column",
        voxel_size: float | None = None,
        stencil: int = 6,
    ):
        super().__init__()
        self.drum_radius = positive(drum_radius, "drum_radius")
        self.cell_size = positive(cell_size, "cell_size")
        if self.cell_size > 2 * self.drum_radius:
            raise ConfigError(f"cell_size {cell_size!r} exceeds the drum diameter")
        self.length_range = axial_range(length_range)
        self.t_start = None if t_start is None else float(t_start)
        if solid not in SECTION_SOLIDS:
            raise ConfigError(f"solid must be 'column' or 'voxel', got {solid!r}")
        self.solid = solid
        self.voxel_size = None if voxel_size is None else positive(voxel_size, "voxel_size")
        self.stencil = positive_int(stencil, "stencil")
        self.n_cells = int(math.ceil(2 * self.drum_radius / self.cell_size - 1e-9))
        self._half = 0.5 * self.n_cells * self.cell_size
        self._voxel_used = self.voxel_size
        self._stencil_pts, self._stencil_w = _disc_stencil(self.stencil)

    # ------------------------------------------------------------------ geometry
    @property
    def edges(self) -> np.ndarray:
        """Cell edges (m) along x and along y, shape ``(n_cells + 1,)``."""
        return -self._half + self.cell_size * np.arange(self.n_cells + 1)

    @property
    def centres(self) -> np.ndarray:
        """Cell centres (m) along x and along y, shape ``(n_cells,)``."""
        e = self.edges
        return 0.5 * (e[:-1] + e[1:])

    @property
    def cell_volume(self) -> float:
        """Geometric volume of a cell's prism ``cell x cell x [zlo, zhi)``, m^3."""
        zlo, zhi = self.length_range
        return self.cell_size**2 * (zhi - zlo)

    @property
    def params(self) -> dict:
        """Parameters of the map; ``voxel_size`` is the value used (after a frame if auto)."""
        return {
            "drum_radius": self.drum_radius,
            "cell_size": self.cell_size,
            "length_range": self.length_range,
            "n_cells": self.n_cells,
            "t_start": self.t_start,
            "solid": self.solid,
            "voxel_size": self._voxel_used if self.solid == "voxel" else None,
            "stencil": self.stencil if self.solid == "column" else None,
        }

    def cell_of_point(self, points) -> np.ndarray:
        """Flat cell index ``ix * n_cells + iy`` (int64, shape (M,)) of each point (M, 3), m, by
        (x, y); -1 off the grid.

        The z coordinate is not looked at (the voxel path passes the axial range separately).
        """
        p = np.asarray(points, dtype=float)
        return self._cell_xy(p[:, 0], p[:, 1])

    def _cell_xy(self, x, y) -> np.ndarray:
        n = self.n_cells
        fx = np.floor((x + self._half) * (1.0 / self.cell_size))
        fy = np.floor((y + self._half) * (1.0 / self.cell_size))
        ok = (fx >= 0) & (fx < n) & (fy >= 0) & (fy < n)
        return np.where(ok, fx * n + fy, -1).astype(np.int64)

    # ------------------------------------------------------------------ accumulation
    def _start(self) -> dict:
        m = self.n_cells * self.n_cells
        return {
            "n_frames": 0,
            "count": np.zeros(m),
            "vx": np.zeros(m),
            "vy": np.zeros(m),
            "speed": np.zeros(m),
            "solid": np.zeros(m),
        }

    def _window(self, time):
        if time is not None and self.t_start is not None and float(time) < self.t_start:
            return None
        return self._acc  # one window: every kept frame goes into the same sums

    def _add(self, acc: dict, positions, velocities, radii) -> None:
        pos, vel, rad = frame_arrays(positions, velocities, radii)
        if rad is None:
            raise AnalysisError("the section needs the particle radii")
        m = self.n_cells * self.n_cells
        zlo, zhi = self.length_range
        inz = (pos[:, 2] >= zlo) & (pos[:, 2] < zhi)
        cell = self.cell_of_point(pos)
        sel = inz & (cell >= 0)
        c = cell[sel]
        v = vel[sel]
        acc["n_frames"] += 1
        acc["count"] += np.bincount(c, minlength=m)
        acc["vx"] += np.bincount(c, weights=v[:, 0], minlength=m)
        acc["vy"] += np.bincount(c, weights=v[:, 1], minlength=m)
        acc["speed"] += np.bincount(c, weights=np.sqrt(np.einsum("ij,ij->i", v, v)), minlength=m)
        acc["solid"] += self._solid_volume(pos, rad, inz) / self.cell_volume

    def _solid_volume(self, pos, rad, inz) -> np.ndarray:
        """Solid volume per cell (flat, ``(n_cells**2,)``, m^3) of one frame, by ``solid``."""
        rule = {"column": self._column_solid, "voxel": self._voxel_solid}[self.solid]
        return rule(pos, rad, inz)

    def _column_solid(self, pos, rad, inz) -> np.ndarray:
        """``solid="column"``: each sphere's exact volume spread over the cells by its stencil."""
        m = self.n_cells * self.n_cells
        p, r = pos[inz], rad[inz]
        if len(r) == 0:
            return np.zeros(m)
        x = (p[:, 0:1] + r[:, None] * self._stencil_pts[None, :, 0]).ravel()
        y = (p[:, 1:2] + r[:, None] * self._stencil_pts[None, :, 1]).ravel()
        w = ((4.0 / 3.0 * np.pi * r**3)[:, None] * self._stencil_w[None, :]).ravel()
        cell = self._cell_xy(x, y)
        ok = cell >= 0
        return np.bincount(cell[ok], weights=w[ok], minlength=m)

    def _voxel_solid(self, pos, rad, inz) -> np.ndarray:
        """``solid="voxel"``: the lattice count on the cells' prisms, cut at the z range."""
        m = self.n_cells * self.n_cells
        zlo, zhi = self.length_range
        reach = (pos[:, 2] + rad > zlo) & (pos[:, 2] - rad < zhi) & (rad > 0)
        if not np.any(reach):
            return np.zeros(m)
        h = self.voxel_size if self.voxel_size is not None else default_voxel_size(rad)
        self._voxel_used = h
        return sphere_volume_in_bins(
            pos[reach], rad[reach], self.cell_of_point, m, h, prism_z_range=self.length_range
        )

    def _conclude(self) -> dict:
        """Turn the sums into averages. Raises AnalysisError if no frame was accumulated."""
        if self._acc is None or self._acc["n_frames"] == 0:
            raise AnalysisError(f"no frame was accumulated ({self.n_ignored} ignored before t_start)")
        a = self._acc
        n = self.n_cells
        nf = a["n_frames"]
        cnt = a["count"]

        def cw(s):
            out = np.full(s.shape, np.nan)
            np.divide(s, cnt, out=out, where=cnt > 0)
            return out.reshape(n, n)

        return {
            "n_frames": nf,
            "count": (cnt / nf).reshape(n, n),
            "vx": cw(a["vx"]),
            "vy": cw(a["vy"]),
            "speed": cw(a["speed"]),
            "solid_fraction": (a["solid"] / nf).reshape(n, n),
        }

    def compute(self, positions, velocities, radii) -> SectionField:
        """One frame: prepare, accumulate, conclude (arrays as :meth:`accumulate`)."""
        return self.prepare().accumulate(None, positions, velocities, radii).conclude()

    # ------------------------------------------------------------------ results
    n_frames = result("n_frames", "Frames averaged.")

    count = result("count", "Mean particle centres per cell and frame, shape ``(n, n)`` indexed [ix, iy].")

    vx = result("vx", "Count-weighted mean v_x per cell, m/s, ``(n, n)``; NaN where none was seen.")

    vy = result("vy", "Count-weighted mean v_y per cell, m/s, ``(n, n)``; NaN where none was seen.")

    speed = result("speed", "Count-weighted mean |v| per cell, m/s, ``(n, n)``; NaN where none was seen.")

    solid_fraction = result("solid_fraction", "Mean solid fraction per cell, ``(n, n)`` indexed [ix, iy].")

    def to_dataframe(self) -> pd.DataFrame:
        """One row per cell: x, y (cell centre, m), vx, vy, speed, count, solid_fraction."""
        cx = self.centres
        X, Y = np.meshgrid(cx, cx, indexing="ij")
        return pd.DataFrame(
            {
                "x": X.ravel(),
                "y": Y.ravel(),
                "vx": self.vx.ravel(),
                "vy": self.vy.ravel(),
                "speed": self.speed.ravel(),
                "count": self.count.ravel(),
                "solid_fraction": self.solid_fraction.ravel(),
            }
        )

    # ------------------------------------------------------------------ free surface
    def angle_of_repose(
        self,
        pipe_radius: float | None = None,
        *,
        threshold: float = 0.5,
        x_fraction: float = 0.6,
        bulk: float | None = None,
        min_columns: int = 3,
        wall_clearance: float = 1.0,
    ) -> ReposeFit:
        """Dynamic angle of repose of the free surface from the averaged solid-fraction map
        (:func:`fit_free_surface` of this map; arguments as there)."""
        return fit_free_surface(self.solid_fraction, self.centres, self.cell_size, self.drum_radius, pipe_radius,
                                threshold=threshold, x_fraction=x_fraction, bulk=bulk,
                                min_columns=min_columns, wall_clearance=wall_clearance)


def solid_fraction_grid(section: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, float]:
    """The solid-fraction map of a ``section.csv`` table (:meth:`SectionField.to_dataframe`).

    Returns
    -------
    solid_fraction : ndarray, shape (n, n)
        Indexed ``[ix, iy]``, as :attr:`SectionField.solid_fraction`.
    centres : ndarray, shape (n,)
        Cell centres along x and along y (m), as the table holds them.
    cell_size : float
        The cell edge (m), the mean spacing of the centres. It may differ from the cell the map was
        made with in its last bits, enough to move a column across a pipe's shadow edge when that
        edge falls on a cell's: pass the exact one to :func:`fit_free_surface` when it is known.

    Raises
    ------
    AnalysisError
        If the table is not a square grid of equally spaced cells, the same along x and y, or a
        cell's solid fraction is not a finite number.
    """
    xs, ys = np.unique(section["x"].to_numpy(float)), np.unique(section["y"].to_numpy(float))
    n = xs.size
    steps = np.diff(xs)
    if (n < 2 or not np.array_equal(xs, ys) or len(section) != n * n
            or not np.allclose(steps, steps[0], rtol=1e-6, atol=0)):
        raise AnalysisError(f"section map is not a square grid of equal cells ({len(section)} rows, "
                            f"{xs.size} x and {ys.size} y values)")
    grid = section.pivot(index="x", columns="y", values="solid_fraction").reindex(index=xs, columns=ys).to_numpy(float)
    if not np.isfinite(grid).all():
        raise AnalysisError(f"section map has {int((~np.isfinite(grid)).sum())} cell(s) without a finite solid fraction")
    return grid, xs, float(steps.mean())


def fit_free_surface(
    solid_fraction: np.ndarray,
    centres: np.ndarray,
    cell_size: float,
    drum_radius: float,
    pipe_radius: float | None = None,
    *,
    threshold: float = 0.5,
    x_fraction: float = 0.6,
    bulk: float | None = None,
    min_columns: int = 3,
    wall_clearance: float = 1.0,
) -> ReposeFit:
    """The free surface of a solid-fraction map and the straight line fitted to it.

    For each x column with ``|x| < x_fraction * Rd`` (and, given ``pipe_radius``, outside the
    pipe's shadow ``|x| < pipe_radius + cell_size / 2``), the surface is the height at which the
    solid fraction, read downwards from the top, first reaches ``threshold * bulk``: linear
    interpolation between the centre of the topmost cell at or above that level and the cell
    above it. A line fitted to these heights gives the angle (degrees, positive when the surface
    rises towards +x) and the rms residual (m).

    Which surface this finds depends on ``threshold``. At half the bulk (the default) it is the
    top of the dense bed; where the flow down the surface is dilute (a cascading bed, the stream
    leaving a big pipe) that bed lies under the flow, and the heights step from the top of the
    material on the lifted side to the bed below the stream. A low threshold finds the top of the
    material everywhere, the outline of the flow (:mod:`drumlig.analyse.surface`).

    Parameters
    ----------
    solid_fraction : ndarray, shape (n, n)
        Mean solid fraction per cell, indexed ``[ix, iy]``, on the square grid of
        :class:`SectionField`.
    centres : ndarray, shape (n,)
        Cell centres along x and along y (m).
    cell_size : float
        Cell edge (m).
    drum_radius : float
        Drum inner radius Rd (m).
    pipe_radius : float, optional
        The pipe's radius (m): its shadow's columns and its cells are left out.
    threshold : float
        Fraction of the bulk solid fraction at which the surface is placed, in (0, 1).
    x_fraction : float
        Columns with ``|x| < x_fraction * Rd`` are read, in (0, 1].
    bulk : float, optional
        The bulk solid fraction. Default: the 75th percentile of the solid fraction of the cells
        that lie wholly inside the drum (and wholly outside the pipe, given ``pipe_radius``) and
        hold solid.
    min_columns : int
        The fewest columns a line is fitted to.
    wall_clearance : float
        Columns whose topmost dense cell is the top row of the grid, or with no dense cell, are
        skipped, and so are columns whose surface lies less than ``wall_clearance`` cells from
        the drum's wall, ``|y| = sqrt(Rd^2 - x^2)``: in a drum filled far above its axis the bed
        rises against the wall on the lifted side, and that boundary is the wall, not a free
        surface (a fit through it flattens the angle); the same test at the lower wall drops a
        column a thin bed only covers.

    Raises
    ------
    ConfigError
        For a threshold, x_fraction, bulk, pipe_radius or wall_clearance out of range.
    AnalysisError
        If fewer than ``min_columns`` columns remain, or the map holds no solid inside the drum.
    """
    sf = np.asarray(solid_fraction, dtype=float)
    if not 0 < threshold < 1:
        raise ConfigError(f"threshold must be in (0, 1), got {threshold!r}")
    if not 0 < x_fraction <= 1:
        raise ConfigError(f"x_fraction must be in (0, 1], got {x_fraction!r}")
    if not (math.isfinite(wall_clearance) and wall_clearance >= 0):
        raise ConfigError(f"wall_clearance must be a number of cells >= 0, got {wall_clearance!r}")
    rp = None if pipe_radius is None else positive(pipe_radius, "pipe_radius")
    c = np.asarray(centres, dtype=float)
    if sf.shape != (c.size, c.size):
        raise ConfigError(f"solid_fraction must be a square map of {c.size} x {c.size} cells, got shape {sf.shape}")
    half = 0.5 * cell_size
    if bulk is None:
        bulk = _bulk_solid_fraction(sf, c, half, drum_radius, rp)
    else:
        bulk = positive(bulk, "bulk")
    level = threshold * bulk
    cols = np.abs(c) < x_fraction * drum_radius
    if rp is not None:
        cols &= np.abs(c) >= rp + half
    xs, ys, x_wall, y_wall = [], [], [], []
    for i in np.flatnonzero(cols):
        y = _surface_height(sf[i], c, cell_size, level)
        if y is None:
            continue
        wall = math.sqrt(max(drum_radius**2 - c[i] ** 2, 0.0))
        if min(wall - y, y + wall) < wall_clearance * cell_size:  # the upper wall, or the lower
            x_wall.append(c[i])
            y_wall.append(y)
            continue
        ys.append(y)
        xs.append(c[i])
    xs, ys = np.asarray(xs), np.asarray(ys)
    if xs.size < max(2, int(min_columns)):
        raise AnalysisError(f"only {xs.size} columns show a free surface (need {max(2, int(min_columns))})")
    slope, intercept = np.polyfit(xs, ys, 1)
    resid = ys - (slope * xs + intercept)
    return ReposeFit(
        angle=float(np.degrees(np.arctan(slope))),
        residual=float(np.sqrt(np.mean(resid**2))),
        slope=float(slope),
        intercept=float(intercept),
        x=xs,
        y_surface=ys,
        bulk=bulk,
        threshold=level,
        x_wall=np.asarray(x_wall),
        y_wall=np.asarray(y_wall),
    )


def _bulk_solid_fraction(sf: np.ndarray, c: np.ndarray, half: float, drum_radius: float, rp: float | None) -> float:
    """The 75th percentile of the solid fraction of the cells wholly inside the drum (and wholly
    outside the pipe) that hold solid: the bed's, not the cut cells' at its walls."""
    X, Y = np.meshgrid(c, c, indexing="ij")
    far = np.hypot(np.abs(X) + half, np.abs(Y) + half)  # farthest corner from the axis
    inside = far <= drum_radius
    if rp is not None:
        near = np.hypot(np.maximum(np.abs(X) - half, 0), np.maximum(np.abs(Y) - half, 0))
        inside &= near >= rp
    vals = sf[inside & (sf > 0)]
    if vals.size == 0:
        raise AnalysisError("no solid inside the drum: cannot find the bulk solid fraction")
    return float(np.percentile(vals, 75))


def _surface_height(profile: np.ndarray, c: np.ndarray, cell_size: float, level: float) -> float | None:
    """Where a column's solid fraction, read downwards, first reaches ``level`` (m); None for a
    column with no cell at that level or whose topmost one is the grid's top row."""
    dense = np.flatnonzero(profile >= level)
    if dense.size == 0 or dense[-1] + 1 >= profile.size:
        return None
    j = int(dense[-1])
    s0, s1 = profile[j], profile[j + 1]
    return float(c[j] + (s0 - level) / (s0 - s1) * cell_size)


def _disc_stencil(s: int) -> tuple[np.ndarray, np.ndarray]:
    """Sub-points (in units of the radius) over a unit disc and weights summing to 1.

    Midpoints of an ``s x s`` grid over ``[-1, 1]^2``; the weight of a point is the chord
    ``2 sqrt(1 - u^2 - v^2)`` of the unit sphere above it (points outside the disc dropped).
    """
    f = (np.arange(s) + 0.5) / s * 2.0 - 1.0
    u, v = (a.ravel() for a in np.meshgrid(f, f, indexing="ij"))
    d2 = u * u + v * v
    keep = d2 < 1.0
    if not np.any(keep):  # s == 1: the centre
        return np.zeros((1, 2)), np.ones(1)
    w = 2.0 * np.sqrt(1.0 - d2[keep])
    return np.stack([u[keep], v[keep]], axis=1), w / w.sum()
