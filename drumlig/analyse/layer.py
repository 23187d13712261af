"""The flowing layer's depth in a cross-section map, and where the pipe's bottom lies against it.

The grains flowing down the free surface form a layer over a bed that turns with the drum. In the
lab frame the velocity along the downhill direction of the surface changes sign at the layer's
base, the usual definition of a rotating drum's flowing layer. The pipe sits on the axis, so its
bottom lies ``h + Rp`` below the surface, ``h`` being the signed distance from the axis to the
fitted free surface (positive above the axis). The ratio of the two depths, the *reach*, says
whether the layer runs deeper than the pipe's bottom (reach below 1: grains can pass under it).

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

#: Where along the surface the depth is read by default (m from the point nearest the axis,
#: positive uphill, towards +x): 0.4 and 0.6 of the paper's drum radius on either side, clear of
#: the paper's largest pipe (Rd/Rp = 10/3, Rp = 0.06 m).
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


def reversal_depth(depths: np.ndarray, u: np.ndarray) -> float:
    """The first depth where the downhill velocity ``u`` goes from positive to zero or negative,
    interpolated linearly between samples; NaN without one (no layer, or a gap or the wall
    reached first). ``depths`` and ``u`` have shape (n,)."""
    for i in range(1, len(depths)):
        a, b = u[i - 1], u[i]
        if np.isfinite(a) and np.isfinite(b) and a > 0 >= b:
            return float(depths[i - 1] + a / (a - b) * (depths[i] - depths[i - 1]))
    return math.nan


def layer_depths(section: pd.DataFrame, slope: float, intercept: float, max_depth: float,
                 offsets: Sequence[float] = OFFSETS, step: float = STEP) -> np.ndarray:
    """The flowing layer's depth (m) on the normal at each offset, shape (len(offsets),).

    Parameters
    ----------
    section : DataFrame
        Cell centres ``x``, ``y`` (m) of a square grid and the mean velocity ``vx``, ``vy`` (m/s),
        NaN in empty cells.
    slope, intercept : float
        The fitted free surface ``y = slope x + intercept`` (intercept in m).
    max_depth : float
        How far along each normal to look (m); the drum's diameter reads every normal whole.
    """
    xs, ys = np.unique(section["x"]), np.unique(section["y"])

    def field(col: str) -> RegularGridInterpolator:
        grid = section.pivot(index="x", columns="y", values=col).reindex(index=xs, columns=ys).to_numpy(float)
        return RegularGridInterpolator((xs, ys), grid, bounds_error=False, fill_value=np.nan)

    vx, vy = field("vx"), field("vy")
    p0, t, n, _ = surface_frame(slope, intercept)
    depths = np.arange(0.0, max_depth, step)
    out = []
    for off in offsets:
        pts = (p0 - off * t)[None, :] + depths[:, None] * n[None, :]
        out.append(reversal_depth(depths, vx(pts) * t[0] + vy(pts) * t[1]))
    return np.array(out)


@dataclass(frozen=True)
class FlowingLayer:
    """The layer's depth on each normal and the pipe's bottom against it (lengths in m)."""

    depths: tuple[float, ...]
    offsets: tuple[float, ...]
    surface_height: float
    pipe_bottom_depth: float

    @property
    def depth(self) -> float:
        """Mean over the normals that found the layer's base; NaN if none did."""
        d = np.array(self.depths)
        return float(np.nanmean(d)) if np.isfinite(d).any() else math.nan

    @property
    def depth_range(self) -> tuple[float, float]:
        d = np.array(self.depths)
        return (float(np.nanmin(d)), float(np.nanmax(d))) if np.isfinite(d).any() else (math.nan, math.nan)

    @property
    def reach(self) -> float:
        """Pipe bottom depth over the mean layer depth: below 1, the layer runs under the pipe."""
        return self.pipe_bottom_depth / self.depth if self.depth > 0 else math.nan

    def as_dict(self) -> dict:
        lo, hi = self.depth_range
        return {"surface_height": self.surface_height, "pipe_bottom_depth": self.pipe_bottom_depth,
                "layer_depth": self.depth, "layer_depth_min": lo, "layer_depth_max": hi, "reach": self.reach}


def flowing_layer(section: pd.DataFrame, slope: float, intercept: float, drum_radius: float, pipe_radius: float,
                  offsets: Sequence[float] = OFFSETS, step: float = STEP) -> FlowingLayer:
    """The flowing layer of a section map against a pipe of ``pipe_radius`` on the axis (m)."""
    d = layer_depths(section, slope, intercept, 2 * drum_radius, offsets, step)
    h = surface_frame(slope, intercept)[3]
    return FlowingLayer(tuple(float(v) for v in d), tuple(offsets), h, h + pipe_radius)
