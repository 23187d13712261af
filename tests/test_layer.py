"""drumlig.analyse.layer on synthetic section maps whose flowing layer has a known depth."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from drumlig.analyse import layer as fl

RD = 0.2


def section_map(slope, intercept, depth, u0=0.5, cell=0.008):
    """A bed under the line y = slope x + intercept whose downhill velocity falls linearly with
    the depth z below it, u = u0 (1 - z / depth): downhill above ``depth``, uphill below (the bed
    turning with the drum); empty above the surface and outside the drum."""
    c = np.arange(-RD + cell / 2, RD, cell)
    x, y = (a.ravel() for a in np.meshgrid(c, c, indexing="ij"))
    p0, t, n, _ = fl.surface_frame(slope, intercept)
    z = (x - p0[0]) * n[0] + (y - p0[1]) * n[1]
    inside = (z >= -cell) & (np.hypot(x, y) < RD)  # one cell of margin so the surface is interpolated
    u = np.where(inside, u0 * (1 - z / depth), np.nan)
    return pd.DataFrame({"x": x, "y": y, "vx": u * t[0], "vy": u * t[1], "speed": np.abs(u),
                         "count": np.where(inside, 5.0, 0.0), "solid_fraction": np.where(inside, 0.6, 0.0)})


def test_surface_frame_is_the_line_and_its_normal():
    p0, t, n, h = fl.surface_frame(1.0, 0.03)
    assert p0[1] == pytest.approx(p0[0] + 0.03)  # on the line
    assert np.dot(p0, t) == pytest.approx(0.0)  # nearest the axis
    assert h == pytest.approx(0.03 / math.sqrt(2)) and np.hypot(*p0) == pytest.approx(h)
    assert t[0] < 0 and n[1] < 0 and np.dot(t, n) == pytest.approx(0.0)  # downhill to -x, normal into the bed
    assert fl.surface_frame(1.0, -0.03)[3] < 0  # a surface below the axis


def test_reversal_depth_interpolates_and_skips_gaps():
    z = np.array([0.0, 0.01, 0.02, 0.03])
    assert fl.reversal_depth(z, np.array([0.3, 0.2, -0.2, -0.4])) == pytest.approx(0.015)
    assert fl.reversal_depth(z, np.array([np.nan, 0.2, 0.1, -0.1])) == pytest.approx(0.025)
    assert math.isnan(fl.reversal_depth(z, np.array([0.3, 0.2, np.nan, np.nan])))  # the wall first
    assert math.isnan(fl.reversal_depth(z, np.array([-0.1, -0.2, -0.3, -0.4])))  # no layer


@pytest.mark.parametrize("slope, intercept, depth", [(1.0, 0.03, 0.07), (0.8, -0.01, 0.05), (1.2, 0.06, 0.1)])
def test_layer_depth_of_a_known_layer(slope, intercept, depth):
    d = fl.layer_depths(section_map(slope, intercept, depth), slope, intercept, 2 * RD)
    assert d.shape == (len(fl.OFFSETS),)
    np.testing.assert_allclose(d, depth, atol=1e-3)


def test_reach_is_the_pipe_bottom_against_the_layer():
    deep = fl.flowing_layer(section_map(1.0, 0.03, 0.07), 1.0, 0.03, RD, 0.02)
    assert deep.pipe_bottom_depth == pytest.approx(0.03 / math.sqrt(2) + 0.02)
    assert deep.depth == pytest.approx(0.07, abs=1e-3) and deep.reach == pytest.approx(0.0412 / 0.07, rel=0.02)
    lo, hi = deep.depth_range
    assert lo <= deep.depth <= hi
    shallow = fl.flowing_layer(section_map(1.0, 0.03, 0.03), 1.0, 0.03, RD, 0.02)
    assert shallow.reach > 1 > deep.reach
    assert set(deep.as_dict()) == {"surface_height", "pipe_bottom_depth", "layer_depth", "layer_depth_min",
                                   "layer_depth_max", "reach"}
    # a bed turning with the drum to its surface (uphill motion everywhere) has no layer: NaN, not a depth
    rigid = section_map(1.0, 0.03, 0.07).assign(vx=lambda d: np.abs(d["vx"]), vy=lambda d: np.abs(d["vy"]))
    assert math.isnan(fl.flowing_layer(rigid, 1.0, 0.03, RD, 0.02).reach)


