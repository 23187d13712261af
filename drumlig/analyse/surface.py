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
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from numpy.polynomial import legendre

from drumlig.errors import ConfigError

#: The fewest surface columns a shape is fitted to: four coefficients need five points to leave
#: a residual.
MIN_COLUMNS = 5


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
