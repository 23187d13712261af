"""drumlig.analyse.layer on synthetic section maps whose layer and bed are known exactly."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drumlig.analyse import layer as fl
from drumlig.errors import ConfigError
from conftest import LAYER_OMEGA as OMEGA, LAYER_RD as RD, section_map

def test_surface_frame_is_the_line_and_its_normal():
    p0, t, n, h = fl.surface_frame(1.0, 0.03)
    assert p0[1] == pytest.approx(p0[0] + 0.03)  # on the line
    assert np.dot(p0, t) == pytest.approx(0.0)  # nearest the axis
    assert h == pytest.approx(0.03 / math.sqrt(2)) and np.hypot(*p0) == pytest.approx(h)
    assert t[0] < 0 and n[1] < 0 and np.dot(t, n) == pytest.approx(0.0)  # downhill to -x, normal into the bed
    assert fl.surface_frame(1.0, -0.03)[3] < 0  # a surface below the axis


def test_reversal_and_base_interpolate_and_skip_gaps():
    z = np.array([0.0, 0.01, 0.02, 0.03])
    assert fl.reversal_depth(z, np.array([0.3, 0.2, -0.2, -0.4])) == pytest.approx(0.015)
    assert fl.reversal_depth(z, np.array([np.nan, 0.2, 0.1, -0.1])) == pytest.approx(0.025)
    assert math.isnan(fl.reversal_depth(z, np.array([0.3, 0.2, np.nan, np.nan])))  # the wall first
    assert math.isnan(fl.reversal_depth(z, np.array([-0.1, -0.2, -0.3, -0.4])))  # no downhill motion
    # the base: below the peak (1.0 at 0.01), where it falls to 0.1
    assert fl.base_depth(z, np.array([0.5, 1.0, 0.3, 0.0]), 0.1) == pytest.approx(0.02 + 0.2 / 0.3 * 0.01)
    assert math.isnan(fl.base_depth(z, np.zeros(4), 0.1))  # no layer


@pytest.mark.parametrize("slope, intercept, depth", [(1.0, 0.03, 0.07), (0.8, -0.01, 0.05), (1.2, 0.06, 0.1)])
def test_depths_of_a_known_layer_on_a_turning_bed(slope, intercept, depth):
    layer = fl.flowing_layer(section_map(slope, intercept, depth), slope, intercept, RD, 0.02, OMEGA)
    h = intercept / math.hypot(1, slope)
    # the layer's base, relative to the rotation: u0 (1 - z/depth) falls to a tenth at 0.9 depth
    np.testing.assert_allclose(layer.layer_depths, 0.9 * depth, atol=1e-3)
    # the lab frame: omega (h - z) + u0 (1 - z/depth) = 0
    zero = (OMEGA * h + 0.5) / (OMEGA + 0.5 / depth)
    np.testing.assert_allclose(layer.zero_depths, zero, atol=1e-3)
    assert layer.pipe_bottom_depth == pytest.approx(h + 0.02)
    assert layer.reach == pytest.approx((h + 0.02) / zero, rel=0.01)


def test_a_rigid_bed_above_the_axis_moves_downhill_but_has_no_layer():
    """No flow at all, the surface 21 mm above the axis: the lab-frame velocity turns at h (the
    bed's own rotation), and the flowing layer is absent (NaN), not h."""
    layer = fl.flowing_layer(section_map(1.0, 0.03, 0.0), 1.0, 0.03, RD, 0.02, OMEGA)
    np.testing.assert_allclose(layer.zero_depths, 0.03 / math.sqrt(2), atol=1e-3)
    assert math.isnan(layer.depth) and all(math.isnan(d) for d in layer.layer_depths)


def test_normals_off_the_chord_are_left_out():
    """A surface 0.18 m above the axis: its chord is 0.087 m each side, so the normals at 0.12 m start
    outside the drum and give no depth, where the ones at 0.08 m still do."""
    layer = fl.flowing_layer(section_map(0.0, 0.18, 0.01), 0.0, 0.18, RD, 0.02, OMEGA)
    by_offset = dict(zip(layer.offsets, layer.zero_depths))
    assert math.isnan(by_offset[0.12]) and math.isnan(by_offset[-0.12])
    assert np.isfinite(by_offset[0.08]) and np.isfinite(by_offset[-0.08])
    assert layer.as_dict()["normals"] == 2


def test_layer_options_are_checked_and_scale_with_the_drum():
    assert fl.LayerOptions().offsets == fl.OFFSET_FRACTIONS
    for bad, match in [({"offsets": ()}, "offsets"), ({"offsets": (0.4, 1.2)}, "offsets"),
                       ({"offsets": "0.4"}, "offsets"), ({"step": 0}, "step"), ({"base_fraction": 1.0}, "base_fraction"),
                       ({"min_peak_fraction": -0.1}, "min_peak_fraction"), ({"step": True}, "step")]:
        with pytest.raises(ConfigError, match=match):
            fl.LayerOptions(**bad)
    slope, intercept, depth = 1.0, 0.03, 0.07
    sec = section_map(slope, intercept, depth)
    repose = {"slope": slope, "intercept": intercept, "angle": 45.0}
    # on the paper's drum the defaults are OFFSETS in m, to the bit
    default = fl.layer_of_map(sec, repose, RD, 0.02, OMEGA)
    assert default == fl.flowing_layer(sec, slope, intercept, RD, 0.02, OMEGA)
    assert default.offsets == fl.OFFSETS
    # a drum of half the size reads at half the offsets: the same known layer, scaled
    half = section_map(slope, intercept / 2, depth / 2, cell=0.004, rd=RD / 2)
    small = fl.layer_of_map(half, {"slope": slope, "intercept": intercept / 2}, RD / 2, 0.01, OMEGA,
                            fl.LayerOptions(offsets=(-0.6, 0.6), base_fraction=0.5))
    assert small.offsets == (-0.06, 0.06)
    np.testing.assert_allclose(small.layer_depths, 0.5 * depth / 2, atol=1e-3)  # u0 halves at half the depth
    assert fl.layer_of_map(sec, {"angle": None, "error": "no surface"}, RD, 0.02, OMEGA) is None


def test_offsets_are_uphill_and_every_option_reaches_the_reading():
    # a layer that deepens uphill: 0.06 m at the point nearest the axis, +0.1 m per m along the surface
    slope, intercept = 1.0, 0.03
    sec = section_map(slope, intercept, 0.06, depth_slope=0.1)
    repose = {"slope": slope, "intercept": intercept}
    up, down = (fl.layer_of_map(sec, repose, RD, 0.02, OMEGA, fl.LayerOptions(offsets=(o,))) for o in (0.5, -0.5))
    assert up.offsets == (0.1,) and down.offsets == (-0.1,)
    assert up.depth == pytest.approx(0.9 * 0.07, abs=1e-3) and down.depth == pytest.approx(0.9 * 0.05, abs=1e-3)
    # a peak threshold above the layer's 0.5 m/s finds no layer; the lab-frame depth does not need one
    none = fl.layer_of_map(sec, repose, RD, 0.02, OMEGA, fl.LayerOptions(min_peak_fraction=0.5 / (OMEGA * RD) + 0.01))
    assert all(math.isnan(d) for d in none.layer_depths) and math.isfinite(none.zero_depth)
    # the step is the sampling of each normal: a coarse one moves the interpolated crossing
    fine = fl.layer_of_map(sec, repose, RD, 0.02, OMEGA)
    coarse = fl.layer_of_map(sec, repose, RD, 0.02, OMEGA, fl.LayerOptions(step=0.03))
    assert coarse.zero_depth != pytest.approx(fine.zero_depth, abs=1e-4)
