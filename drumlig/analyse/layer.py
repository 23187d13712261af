"""The flowing layer in a cross-section map, and where the pipe's bottom lies against it.

The grains flowing down the free surface form a layer over a bed that turns with the drum. Two
depths below the fitted surface are read on lines normal to it:

- the flowing layer's base, where the velocity relative to the drum's rigid rotation has fallen
  to a small fraction of its peak (the layer's thickness);
- the lab-frame zero-velocity depth, where the velocity along the surface turns from downhill to
  uphill. The pipe is fixed in the lab and sits on the axis, its bottom ``h + Rp`` below the
  surface (``h``: the signed distance from the axis to the surface, positive above), so grains
  pass under it only if they still move downhill there. Their ratio, the *reach*
  ``(h + Rp) / zero depth``, is below 1 when they do.

In a drum filled past its axis (``h > 0``) the two differ: the bed's rigid rotation itself moves
downhill above the axis level, so the zero-velocity depth is at least ``h``.

The map is ``SectionField.to_dataframe()`` (``section.csv``) and the surface is its fitted line
(``SectionField.angle_of_repose``, ``repose.json``). The depth is read on lines normal to the
surface at several offsets along it from the point nearest the axis, all clear of the pipe, so
that the pipe's own wake is not read as the layer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import pandas as pd
from scipy.interpolate import RegularGridInterpolator

from drumlig.errors import ConfigError

#: Where along the surface the depth is read by default, in drum radii from the point nearest
#: the axis (positive uphill, towards +x): clear of the paper's largest pipe (Rp = 0.3 Rd).
OFFSET_FRACTIONS = (-0.6, -0.4, 0.4, 0.6)
#: The same in m for the paper's drum (Rd = 0.2 m).
OFFSETS = (-0.12, -0.08, 0.08, 0.12)
#: Default sampling step along the normal (m): a quarter of the paper's bead diameter.
STEP = 0.002


def surface_frame(slope: float, intercept: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """The fitted free surface ``y = slope x + intercept`` as a frame.

    Returns
    -------
    p0 : ndarray, shape (2,)
        The surface's point nearest the axis (m).
    t : ndarray, shape (2,)
        Unit downhill direction along the surface (towards -x in drumlig's frame).
    n : ndarray, shape (2,)
        Unit normal into the bed.
    h : float
        Signed distance from the axis to the surface (m), positive when the surface is above it.
    """
    k = math.hypot(1.0, slope)
    t = -np.array([1.0, slope]) / k
    n = np.array([slope, -1.0]) / k
    p0 = np.array([-slope * intercept, intercept]) / (1.0 + slope * slope)
    return p0, t, n, intercept / k


def _first_fall(depths: np.ndarray, u: np.ndarray, level: float, start: int = 0) -> float:
    """The first depth at or after ``depths[start]`` where ``u`` goes from above ``level`` to
    ``level`` or below, interpolated linearly between the two samples; NaN without one. Samples
    with a NaN on either side (an empty cell, the wall) do not count."""
    for i in range(start + 1, len(depths)):
        a, b = u[i - 1], u[i]
        if np.isfinite(a) and np.isfinite(b) and a > level >= b:
            return float(depths[i - 1] + (a - level) / (a - b) * (depths[i] - depths[i - 1]))
    return math.nan


def reversal_depth(depths: np.ndarray, u: np.ndarray) -> float:
    """The first depth where the downhill velocity ``u`` goes from positive to zero or negative;
    NaN without one (no downhill motion, or a gap or the wall reached first). ``depths`` and
    ``u`` have shape (n,)."""
    return _first_fall(depths, u, 0.0)


def normal_profiles(section: pd.DataFrame, slope: float, intercept: float, drum_radius: float,
                    offsets: Sequence[float] = OFFSETS, step: float = STEP) -> tuple[np.ndarray, np.ndarray]:
    """The lab-frame downhill velocity on the normal to the surface at each offset.

    Parameters
    ----------
    section : DataFrame
        Cell centres ``x``, ``y`` (m) of a square grid and the mean velocity ``vx``, ``vy`` (m/s),
        NaN in empty cells.
    slope, intercept : float
        The fitted free surface ``y = slope x + intercept`` (intercept in m).
    drum_radius : float
        m; a normal whose foot lies outside the drum (the chord is shorter than the offset) is NaN.

    Returns
    -------
    depths : ndarray, shape (m,)
        Depth below the surface (m), 0 to the drum's diameter.
    u : ndarray, shape (len(offsets), m)
        Velocity along the downhill direction ``t`` (m/s), NaN in empty cells and off the map.
    """
    xs, ys = np.unique(section["x"]), np.unique(section["y"])

    def field(col: str) -> RegularGridInterpolator:
        grid = section.pivot(index="x", columns="y", values=col).reindex(index=xs, columns=ys).to_numpy(float)
        return RegularGridInterpolator((xs, ys), grid, bounds_error=False, fill_value=np.nan)

    vx, vy = field("vx"), field("vy")
    p0, t, n, _ = surface_frame(slope, intercept)
    depths = np.arange(0.0, 2 * drum_radius, step)
    u = np.full((len(offsets), len(depths)), np.nan)
    for i, off in enumerate(offsets):
        foot = p0 - off * t
        if np.hypot(*foot) >= drum_radius:
            continue
        pts = foot[None, :] + depths[:, None] * n[None, :]
        u[i] = vx(pts) * t[0] + vy(pts) * t[1]
    return depths, u


def base_depth(depths: np.ndarray, u_rel: np.ndarray, fraction: float, min_peak: float = 0.0) -> float:
    """The flowing layer's base on one normal: below the peak of the velocity relative to the
    drum's rigid rotation ``u_rel`` (shape (m,), m/s), the first depth where it falls to
    ``fraction`` of that peak; NaN without a peak above ``min_peak``."""
    if not np.isfinite(u_rel).any() or np.nanmax(u_rel) <= min_peak:
        return math.nan
    top = int(np.nanargmax(u_rel))
    return _first_fall(depths, u_rel, fraction * u_rel[top], start=top)


#: The flowing layer's base: where the velocity relative to the drum has fallen to this fraction
#: of its peak on the normal (the bed below turns with the drum).
BASE_FRACTION = 0.1
#: A normal has a flowing layer only if its peak relative velocity exceeds this fraction of the
#: drum wall's speed omega Rd (below it, the map's noise on a bed that turns with the drum).
MIN_PEAK_FRACTION = 0.05


@dataclass(frozen=True)
class LayerOptions:
    """Where and how the flowing layer is read off a section map (:func:`flowing_layer`).

    Attributes
    ----------
    offsets : tuple of float
        Positions of the normals along the surface, in drum radii from its point nearest the
        axis (positive uphill), so that one default serves every drum size.
    step : float
        Sampling step along each normal, m.
    base_fraction : float
        The layer's base: where the velocity relative to the drum falls to this fraction of its
        peak (0 < fraction < 1).
    min_peak_fraction : float
        A normal has a layer only if its peak relative velocity exceeds this fraction of
        omega Rd (>= 0).
    """

    offsets: tuple[float, ...] = OFFSET_FRACTIONS
    step: float = STEP
    base_fraction: float = BASE_FRACTION
    min_peak_fraction: float = MIN_PEAK_FRACTION

    def __post_init__(self) -> None:
        offsets = tuple(self.offsets) if isinstance(self.offsets, (list, tuple)) else ()
        if not offsets or not all(_is_number(o) and abs(o) < 1 for o in offsets):
            raise ConfigError(f"layer offsets must be a non-empty list of fractions of the drum radius, "
                              f"each between -1 and 1, got {self.offsets!r}")
        object.__setattr__(self, "offsets", tuple(float(o) for o in offsets))
        if not (_is_number(self.step) and self.step > 0):
            raise ConfigError(f"layer step must be a positive length in m, got {self.step!r}")
        if not (_is_number(self.base_fraction) and 0 < self.base_fraction < 1):
            raise ConfigError(f"layer base_fraction must lie strictly between 0 and 1, got {self.base_fraction!r}")
        if not (_is_number(self.min_peak_fraction) and self.min_peak_fraction >= 0):
            raise ConfigError(f"layer min_peak_fraction must be a number >= 0, got {self.min_peak_fraction!r}")

    def as_dict(self) -> dict:
        return {"offsets": list(self.offsets), "step": self.step, "base_fraction": self.base_fraction,
                "min_peak_fraction": self.min_peak_fraction}


def _is_number(x: object) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _mean(values: Sequence[float]) -> float:
    v = np.array(values, float)
    return float(np.nanmean(v)) if np.isfinite(v).any() else math.nan


def _range(values: Sequence[float]) -> tuple[float, float]:
    v = np.array(values, float)
    return (float(np.nanmin(v)), float(np.nanmax(v))) if np.isfinite(v).any() else (math.nan, math.nan)


@dataclass(frozen=True)
class FlowingLayer:
    """Two depths below the fitted surface on each normal, and the pipe's bottom (lengths in m).

    ``zero_depths``: where the lab-frame velocity along the surface turns from downhill to
    uphill. The pipe is fixed in the lab, so grains pass under it only where they still move
    downhill below its bottom: the *reach* ``pipe_bottom_depth / zero_depth`` below 1. For a
    surface above the axis (``surface_height > 0``) the bed's own rotation moves downhill above
    the axis level, so this depth is at least ``surface_height`` and is not the layer's base.
    ``layer_depths``: the flowing layer's base, where the velocity relative to the drum's rigid
    rotation has fallen to ``fraction`` of its peak (:func:`base_depth`).
    """

    offsets: tuple[float, ...]
    zero_depths: tuple[float, ...]
    layer_depths: tuple[float, ...]
    surface_height: float
    pipe_bottom_depth: float
    fraction: float

    @property
    def zero_depth(self) -> float:
        """Mean over the normals that found it; NaN if none did."""
        return _mean(self.zero_depths)

    @property
    def depth(self) -> float:
        """The flowing layer's depth: mean over the normals that found its base."""
        return _mean(self.layer_depths)

    @property
    def reach(self) -> float:
        """Pipe bottom depth over the mean lab-frame zero-velocity depth: below 1, the grains under
        the pipe's bottom still move downhill."""
        return self.pipe_bottom_depth / self.zero_depth if self.zero_depth > 0 else math.nan

    def as_dict(self) -> dict:
        z_lo, z_hi = _range(self.zero_depths)
        d_lo, d_hi = _range(self.layer_depths)
        return {"surface_height": self.surface_height, "pipe_bottom_depth": self.pipe_bottom_depth,
                "zero_depth": self.zero_depth, "zero_depth_min": z_lo, "zero_depth_max": z_hi,
                "layer_depth": self.depth, "layer_depth_min": d_lo, "layer_depth_max": d_hi, "reach": self.reach,
                "normals": int(np.isfinite(np.array(self.zero_depths, float)).sum()), "base_fraction": self.fraction}


def flowing_layer(section: pd.DataFrame, slope: float, intercept: float, drum_radius: float, pipe_radius: float,
                  omega: float, offsets: Sequence[float] = OFFSETS, step: float = STEP,
                  fraction: float = BASE_FRACTION, min_peak_fraction: float = MIN_PEAK_FRACTION) -> FlowingLayer:
    """The flowing layer of a section map, against a pipe of ``pipe_radius`` (m) on the axis of a
    drum of ``drum_radius`` (m) turning at ``omega`` (rad/s, counter-clockwise seen from +z)."""
    depths, u = normal_profiles(section, slope, intercept, drum_radius, offsets, step)
    h = surface_frame(slope, intercept)[3]
    # the rigid bed's velocity along the downhill direction at depth d below the surface: omega (h - d)
    u_rel = u - omega * (h - depths)[None, :]
    zero = tuple(reversal_depth(depths, row) for row in u)
    base = tuple(base_depth(depths, row, fraction, min_peak_fraction * omega * drum_radius) for row in u_rel)
    return FlowingLayer(tuple(offsets), zero, base, h, h + pipe_radius, fraction)


def layer_of_map(section: pd.DataFrame, repose: dict, drum_radius: float, pipe_radius: float, omega: float,
                 options: LayerOptions | None = None) -> FlowingLayer | None:
    """:func:`flowing_layer` of a section map and its surface fit as ``repose.json`` holds it
    (``slope``, ``intercept``); None when the surface could not be fitted."""
    if not repose or repose.get("slope") is None or repose.get("intercept") is None:
        return None
    o = options if options is not None else LayerOptions()
    # rounded to the picometre so that the paper's drum gets OFFSETS exactly (stable records)
    offsets = tuple(round(f * drum_radius, 12) for f in o.offsets)
    return flowing_layer(section, float(repose["slope"]), float(repose["intercept"]), drum_radius, pipe_radius,
                         omega, offsets, o.step, o.base_fraction, o.min_peak_fraction)
