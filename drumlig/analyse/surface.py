"""The shape of the free surface: how far it departs from the straight line of the repose fit.

A rolling bed has a nearly flat surface; as the Froude number rises the surface bends (the S of
the cascading regime in the rotary-drum literature) before the bed cataracts. The surface heights
the angle-of-repose fit places in each column of the section map (``repose.json``'s ``x`` and
``y_surface``, :meth:`drumlig.analyse.fields.section.SectionField.angle_of_repose`) are expanded
in Legendre polynomials over the span they cover: the second coefficient is a bow (symmetric about
the span's middle) and the third an S (antisymmetric). Over an unbroken span both are orthogonal
to the straight line, so they measure the bending apart from the angle of repose.

The fit skips the columns in the pipe's shadow. A pipe near the surface raises or hollows it
around the axis, in the middle of the span; that shows mostly in the bow, an even shape, while
the S, odd about the middle, is the drum's own bending of the flow.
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
        Legendre P2 coefficient (m): positive when the span's ends lie above the line through
        its middle (a hollow surface), negative for a bulging one.
    s : float
        Legendre P3 coefficient (m): the S. Negative when the surface is steeper in its middle
        than at its ends, positive when it is flatter; P3 is 1 at the upper end (+x), -1 at
        the lower.
    residual : float
        Rms distance (m, along y) of the surface heights from the straight line.
    half_span : float
        Half the x range the columns cover (m).
    n_columns : int
        Columns fitted.
    """

    bow: float
    s: float
    residual: float
    half_span: float
    n_columns: int

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def surface_shape(x: np.ndarray, y_surface: np.ndarray) -> SurfaceShape:
    """The bow and the S of a free surface.

    Parameters
    ----------
    x, y_surface : ndarray, shape (n,)
        Column centres and surface heights (m), as the repose fit records them.

    Raises
    ------
    ConfigError
        With fewer than :data:`MIN_COLUMNS` finite columns, or arrays of different shapes.
    """
    x, y = np.asarray(x, dtype=float).ravel(), np.asarray(y_surface, dtype=float).ravel()
    if x.shape != y.shape:
        raise ConfigError(f"x and y_surface differ in length ({x.size} and {y.size})")
    keep = np.isfinite(x) & np.isfinite(y)
    x, y = x[keep], y[keep]
    if x.size < MIN_COLUMNS:
        raise ConfigError(f"a surface shape needs at least {MIN_COLUMNS} columns, got {x.size}")
    mid, half = 0.5 * (x.max() + x.min()), 0.5 * (x.max() - x.min())
    u = (x - mid) / half
    c = legendre.legfit(u, y, 3)
    slope, intercept = np.polyfit(x, y, 1)
    residual = math.sqrt(float(np.mean((y - (slope * x + intercept)) ** 2)))
    return SurfaceShape(bow=float(c[2]), s=float(c[3]), residual=residual, half_span=float(half),
                        n_columns=int(x.size))


def shape_of_repose(repose: dict) -> SurfaceShape | None:
    """:func:`surface_shape` of the columns ``repose.json`` holds; None without a fit or with too
    few columns."""
    if not repose or repose.get("angle") is None or "x" not in repose or "y_surface" not in repose:
        return None
    try:
        return surface_shape(np.asarray(repose["x"]), np.asarray(repose["y_surface"]))
    except ConfigError:
        return None
