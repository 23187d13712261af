"""The shape of the free surface: how far it departs from the straight line of the repose fit.

A rolling bed has a nearly flat surface; as the Froude number rises the surface bends (the S of
the cascading regime in the rotary-drum literature) before the bed cataracts. The surface heights
the angle-of-repose fit places in each column of the section map (``repose.json``'s ``x`` and
``y_surface``, :meth:`drumlig.analyse.fields.section.SectionField.angle_of_repose`) are fitted
with a cubic in Legendre polynomials of ``x / max|x|``, centred on the drum's axis, where the
pipe is: the second coefficient is a bow (even about the axis) and the third an S (odd). A pipe
near the surface raises or hollows it around the axis, which is even and goes to the bow; the S
is the drum's own bending of the flow.

The four terms are fitted together. On the columns the fit keeps (it skips the pipe's shadow,
and a column may be missing at one end) the Legendre polynomials are not orthogonal, so the bow
and the S are the least-squares cubic's coefficients, not projections: part of a pure S goes to
the straight line, and an uneven set of columns mixes the even and odd parts a little.

Two surfaces are read off the section map. The repose fit's (``repose.json``) places the surface
at half the bulk solid fraction: the top of the dense bed. Where the flow down the surface is
dilute (a cascading bed; the stream leaving a big pipe over the cavity in its lee) that bed lies
under the flow, and its heights step, by 100-155 mm on the paper's drum, from the top of the
material on the lifted side to the bed under the stream. The *outline* (:func:`outline_of_map`)
places it at a tenth of the bulk (:data:`OUTLINE_THRESHOLD`, ``AnalysisOptions.outline_threshold``):
the top of the material everywhere, the outline of the flow the paper's snapshots show.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from numpy.polynomial import legendre

import pandas as pd

from drumlig.analyse.fields.section import fit_free_surface, solid_fraction_grid
from drumlig.errors import AnalysisError, ConfigError

#: The fewest surface columns a shape is fitted to: four coefficients need five points to leave
#: a residual.
MIN_COLUMNS = 5
#: Default of ``AnalysisOptions.outline_threshold``: the outline's level, as a fraction of the bulk
#: solid fraction. On the paper's drum (8 mm cells, 4 mm beads) 0.1 and 0.2 give surfaces that
#: step by at most 17 and 26 mm between neighbouring columns on 14 runs of every pipe at 20-40
#: rpm, where half the bulk steps by up to 155 mm. On a bed without a dilute stream it lies above
#: the half-bulk surface by the saltating grains' layer and parallel to it (C0 20 rpm beta -0.5 at
#: two seeds: 11 mm higher on average, the angle within 0.9 degree).
OUTLINE_THRESHOLD = 0.1


@dataclass(frozen=True)
class SurfaceShape:
    """The free surface's departure from a straight line.

    Attributes
    ----------
    bow : float
        Legendre P2 coefficient (m): positive when the surface's ends lie above the line through
        its middle (a hollow surface), negative for a bulging one.
    s : float
        Legendre P3 coefficient (m), P3 being 1 at the +x end and -1 at the -x end. For a surface
        rising towards +x, as drumlig's drum (turning counter-clockwise) lifts it, negative when
        the surface is steeper in its middle than at its ends, positive when it is flatter.
    residual : float
        Rms distance (m, along y) of the surface heights from their straight least-squares line.
    half_span : float
        The largest ``|x|`` of the columns fitted (m; column centres): the scale of the
        polynomials' argument.
    n_columns : int
        Columns fitted.
    side_columns : int
        Columns on the side of the axis that has fewer: a cubic through one side alone is an
        extrapolation across the other, not the surface's shape.
    largest_step : float
        The largest height step (m) between neighbouring columns (the closest spacing apart, so
        not across the pipe's shadow); NaN without two neighbours. A free surface steps by a few
        mm; several cells is the detection jumping, e.g. from the dilute flow leaving a big pipe
        to the bed below the cavity in its lee.
    """

    bow: float
    s: float
    residual: float
    half_span: float
    n_columns: int
    side_columns: int
    largest_step: float

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def surface_shape(x: np.ndarray, y_surface: np.ndarray, min_abs_x: float = 0.0) -> SurfaceShape:
    """The bow and the S of a free surface, and its rms about a straight line.

    Parameters
    ----------
    x, y_surface : ndarray, shape (n,)
        Column centres and surface heights (m), as the repose fit records them.
    min_abs_x : float
        Columns with ``|x| < min_abs_x`` (m) are left out, so that surfaces around pipes of
        different sizes can be compared on the same columns.

    Raises
    ------
    ConfigError
        With fewer than :data:`MIN_COLUMNS` finite columns kept, all at one ``x``, or arrays of
        different shapes.
    """
    x, y = np.asarray(x, dtype=float).ravel(), np.asarray(y_surface, dtype=float).ravel()
    if x.shape != y.shape:
        raise ConfigError(f"x and y_surface differ in length ({x.size} and {y.size})")
    keep = np.isfinite(x) & np.isfinite(y) & (np.abs(x) >= min_abs_x)
    x, y = x[keep], y[keep]
    if x.size < MIN_COLUMNS:
        raise ConfigError(f"a surface shape needs at least {MIN_COLUMNS} columns, got {x.size}")
    half = float(np.max(np.abs(x)))
    if half <= 0 or np.ptp(x) <= 0:
        raise ConfigError(f"a surface shape needs columns at more than one x, got all at x = {x[0]!r}")
    c = legendre.legfit(x / half, y, 3)
    slope, intercept = np.polyfit(x, y, 1)
    residual = math.sqrt(float(np.mean((y - (slope * x + intercept)) ** 2)))
    return SurfaceShape(bow=float(c[2]), s=float(c[3]), residual=residual, half_span=half, n_columns=int(x.size),
                        side_columns=int(min(np.sum(x > 0), np.sum(x < 0))), largest_step=_largest_step(x, y))


def _largest_step(x: np.ndarray, y: np.ndarray) -> float:
    """The largest ``|dy|`` between columns the closest spacing apart (m); NaN with fewer than two."""
    order = np.argsort(x)
    dx, dy = np.diff(x[order]), np.abs(np.diff(y[order]))
    if dx.size == 0:
        return math.nan
    near = np.isclose(dx, dx.min(), rtol=1e-6)
    return float(dy[near].max())


def shape_of_repose(repose: dict, min_abs_x: float = 0.0) -> SurfaceShape | None:
    """:func:`surface_shape` of the columns ``repose.json`` holds; None without a fit or with too
    few columns."""
    if not repose or repose.get("angle") is None or "x" not in repose or "y_surface" not in repose:
        return None
    try:
        return surface_shape(np.asarray(repose["x"]), np.asarray(repose["y_surface"]), min_abs_x)
    except ConfigError:
        return None


def outline_of_map(section: pd.DataFrame, repose: dict, drum_radius: float, pipe_radius: float,
                   threshold: float = OUTLINE_THRESHOLD, cell_size: float | None = None) -> dict | None:
    """The outline of the flow: the free surface at ``threshold`` of the bulk solid fraction.

    Read off the section map with the repose fit's bulk solid fraction and wall clearance, from
    the same candidate columns (:func:`drumlig.analyse.fields.section.fit_free_surface`), so that
    the two surfaces differ only by their level; the wall test may keep fewer columns at the
    outline's, higher, level.

    Parameters
    ----------
    section : DataFrame
        The section map, ``section.csv`` (:meth:`~drumlig.analyse.fields.section.SectionField.to_dataframe`).
    repose : dict
        The repose fit, ``repose.json`` (its ``bulk`` and ``wall_clearance``).
    drum_radius, pipe_radius : float
        Rd and Rp (m).
    threshold : float
        The outline's level as a fraction of the bulk solid fraction, in (0, 1).
    cell_size : float, optional
        The map's cell edge (m; the analysis's ``resolved.section_cell``). Default: the spacing of
        the table's centres, which may differ in its last bits and so move a column that lies
        on the pipe's shadow edge.

    Returns
    -------
    dict or None
        Keyed as ``repose.json`` (``angle`` deg, ``slope``, ``intercept`` m, ``x``, ``y_surface``
        m, ...) plus ``threshold_fraction``, so :func:`shape_of_repose` and
        :func:`drumlig.analyse.layer.layer_of_map` read it; ``angle`` None and an ``error`` when
        the map is no square grid of finite cells or too few columns show the outline. None
        without a repose fit (no bulk to scale by).

    Raises
    ------
    ConfigError
        For a threshold outside (0, 1).
    KeyError
        For a table without the ``x``, ``y`` or ``solid_fraction`` column.
    """
    if not 0 < threshold < 1:
        raise ConfigError(f"outline_threshold must lie strictly between 0 and 1 (a fraction of the bulk), got {threshold!r}")
    if not repose or repose.get("angle") is None or not repose.get("bulk"):
        return None
    clearance = float(repose.get("wall_clearance", 1.0))
    try:
        sf, centres, cell = solid_fraction_grid(section)
        fit = fit_free_surface(sf, centres, cell if cell_size is None else cell_size, drum_radius, pipe_radius,
                               threshold=threshold, bulk=float(repose["bulk"]), wall_clearance=clearance)
    except AnalysisError as exc:
        return {"angle": None, "error": str(exc), "threshold_fraction": threshold}
    return {**fit.as_dict(), "wall_clearance": clearance, "threshold_fraction": threshold}


def outline_gap(outline: dict | None, repose: dict | None) -> float:
    """The largest height (m) by which the outline lies above the repose fit's surface, over the
    columns both have: a few saltating grains' worth (under 20 mm on the paper's drum) over a dense
    surface, the depth of the stream where the half-bulk surface is the bed under it (100 mm and
    more), whether or not its heights step between neighbours. NaN without both."""
    if not all(fit and fit.get("angle") is not None and "x" in fit and "y_surface" in fit for fit in (outline, repose)):
        return math.nan
    top = dict(zip(np.round(np.asarray(outline["x"], float), 9), np.asarray(outline["y_surface"], float)))
    gaps = [top[x] - y for x, y in zip(np.round(np.asarray(repose["x"], float), 9), np.asarray(repose["y_surface"], float))
            if x in top]
    return float(max(gaps)) if gaps else math.nan
