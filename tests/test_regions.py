"""The bed's central zone, two readings: exact areas on synthetic section maps."""

import math

import numpy as np
import pandas as pd
import pytest

from drumlig.analyse.regions import CORE_SPEED_FRACTION, bed_regions
from drumlig.errors import AnalysisError, ConfigError

RD, CELL, OMEGA, BULK = 0.2, 0.008, 2.0, 0.6


def section_map(fill, velocity):
    """A 50 x 50 map of 8 mm cells: ``fill(x, y)`` the solid fraction, ``velocity(x, y)`` the
    mean (vx, vy); speed is |v| (a field without fluctuations)."""
    c = np.arange(-RD + CELL / 2, RD, CELL)
    x, y = (a.ravel() for a in np.meshgrid(c, c, indexing="ij"))
    sf = fill(x, y)
    vx, vy = velocity(x, y)
    vx, vy = np.where(sf > 0, vx, np.nan), np.where(sf > 0, vy, np.nan)
    return pd.DataFrame({"x": x, "y": y, "vx": vx, "vy": vy, "speed": np.hypot(vx, vy),
                         "count": (sf > 0) * 3.0, "solid_fraction": sf})


def lower_half(x, y):
    return np.where((y < 0) & (np.hypot(x, y) < RD), BULK, 0.0)


def rigid(x, y):
    return -OMEGA * y, OMEGA * x


def at_rest(x, y):
    return np.zeros_like(x), np.zeros_like(x)


def cells(mask):
    return int(np.count_nonzero(mask)) * CELL**2


def test_a_bed_turning_with_the_drum_is_all_plug_and_slow_only_near_the_axis():
    sec = section_map(lower_half, rigid)
    reg = bed_regions(sec, BULK, OMEGA, RD)
    bed = sec["solid_fraction"] > 0
    r = np.hypot(sec["x"], sec["y"])
    assert reg.material_area == pytest.approx(cells(bed))
    assert reg.plug_area == pytest.approx(reg.material_area)
    assert reg.plug_radius == pytest.approx(r[bed].mean())
    # rigid rotation moves at omega r: slow exactly where r < f Rd
    eye = bed & (r < CORE_SPEED_FRACTION * RD)
    assert reg.slow_area == pytest.approx(cells(eye)) and reg.slow_radius == pytest.approx(r[eye].mean())
    assert 0 < reg.slow_area < 0.1 * reg.material_area


def test_a_bed_at_rest_is_all_slow_and_a_plug_only_near_the_axis():
    sec = section_map(lower_half, at_rest)
    reg = bed_regions(sec, BULK, OMEGA, RD, speed_fraction=0.4)
    r = np.hypot(sec["x"], sec["y"])
    assert reg.slow_area == pytest.approx(reg.material_area)
    assert reg.plug_area == pytest.approx(cells((sec["solid_fraction"] > 0) & (r < 0.4 * RD)))


def test_the_drum_turns_counter_clockwise():
    """Turning the other way slips at 2 omega r against the drum: a plug only at the axis."""
    sec = section_map(lower_half, lambda x, y: (OMEGA * y, -OMEGA * x))
    reg = bed_regions(sec, BULK, OMEGA, RD)
    assert reg.plug_area < 0.05 * reg.material_area


def test_material_is_read_at_the_threshold_of_the_bulk():
    # a dilute layer at 0.2 of the bulk over the bed: material at 0.1, not at 0.5
    def layered(x, y):
        inside = np.hypot(x, y) < RD
        return np.where(inside & (y < 0), BULK, np.where(inside & (y < 0.04), 0.2 * BULK, 0.0))

    sec = section_map(layered, rigid)
    low, high = bed_regions(sec, BULK, OMEGA, RD, threshold=0.1), bed_regions(sec, BULK, OMEGA, RD, threshold=0.5)
    dilute = (sec["solid_fraction"] > 0) & (sec["solid_fraction"] < 0.5 * BULK)
    assert low.material_area - high.material_area == pytest.approx(cells(dilute))
    assert high.material_area == pytest.approx(cells(sec["solid_fraction"] == BULK))


def test_a_cell_without_a_velocity_is_not_material():
    sec = section_map(lower_half, rigid)
    full = bed_regions(sec, BULK, OMEGA, RD)
    sec.loc[sec.index[sec["solid_fraction"] > 0][:7], ["vx", "vy", "speed"]] = np.nan
    assert full.material_area - bed_regions(sec, BULK, OMEGA, RD).material_area == pytest.approx(7 * CELL**2)


def test_the_eye_is_read_on_the_mean_velocity_not_the_mean_speed():
    """Fluctuating grains keep the mean |v| up where the mean velocity cancels: the eye is the latter."""
    sec = section_map(lower_half, at_rest)
    sec["speed"] = np.where(sec["solid_fraction"] > 0, OMEGA * RD, np.nan)  # fast grains, no mean motion
    reg = bed_regions(sec, BULK, OMEGA, RD)
    assert reg.material_area > 0 and reg.slow_area == pytest.approx(reg.material_area)


def test_the_exact_cell_is_used_when_given_and_a_wrong_one_refused():
    sec = section_map(lower_half, rigid)
    n = bed_regions(sec, BULK, OMEGA, RD).material_area / CELL**2
    exact = CELL * (1 + 1e-9)
    assert bed_regions(sec, BULK, OMEGA, RD, cell_size=exact).material_area == pytest.approx(n * exact**2, rel=1e-12)
    for bad in (0.01, CELL * (1 + 1e-4), 0.0, -CELL, math.nan):
        with pytest.raises(ConfigError, match="cell_size="):
            bed_regions(sec, BULK, OMEGA, RD, cell_size=bad)


def test_an_empty_zone_has_no_radius():
    sec = section_map(lower_half, lambda x, y: (np.full_like(x, 5.0), np.zeros_like(x)))  # everything fast
    reg = bed_regions(sec, BULK, OMEGA, RD)
    assert reg.slow_area == 0 and math.isnan(reg.slow_radius) and reg.plug_area == 0 and math.isnan(reg.plug_radius)
    assert reg.material_area > 0 and reg.speed_fraction == CORE_SPEED_FRACTION
    empty = bed_regions(section_map(lambda x, y: np.zeros_like(x), rigid), BULK, OMEGA, RD)
    assert empty.material_area == 0 and math.isnan(empty.plug_radius)


@pytest.mark.parametrize("kwargs, word", [({"speed_fraction": 0.0}, "speed_fraction=0.0"),
                                          ({"speed_fraction": 1.0}, "speed_fraction=1.0"),
                                          ({"threshold": 1.5}, "threshold=1.5"),
                                          ({"threshold": math.nan}, "threshold=nan")])
def test_bad_limits_are_refused(kwargs, word):
    with pytest.raises(ConfigError, match=word.replace(".", r"\.")):
        bed_regions(section_map(lower_half, rigid), BULK, OMEGA, RD, **kwargs)


@pytest.mark.parametrize("bulk, omega, word", [(0.0, OMEGA, "bulk=0.0"), (BULK, -1.0, "omega=-1.0"),
                                              (True, OMEGA, "bulk=True"), (None, OMEGA, "bulk=None")])
def test_bad_scales_are_refused(bulk, omega, word):
    with pytest.raises(ConfigError, match=word.replace(".", r"\.")):
        bed_regions(section_map(lower_half, rigid), bulk, omega, RD)


def test_a_table_that_is_no_grid_is_refused():
    with pytest.raises(AnalysisError, match="square grid"):
        bed_regions(section_map(lower_half, rigid).iloc[:-3], BULK, OMEGA, RD)
