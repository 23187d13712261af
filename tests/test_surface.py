"""The free surface: the shape of known surfaces (Legendre coefficients, exactly) and the outline of the flow."""

import math

import numpy as np
import pandas as pd
import pytest
from numpy.polynomial import legendre

from drumlig.analyse.surface import MIN_COLUMNS, shape_of_repose, surface_shape
from drumlig.errors import ConfigError

#: Columns of a 0.2 m drum's repose fit, 8 mm apart, without the shadow of a 2 cm pipe.
X = np.array([x for x in np.arange(-0.116, 0.1161, 0.008) if abs(x) >= 0.024])


def test_a_straight_surface_has_no_shape():
    shape = surface_shape(X, 0.6 * X + 0.01)
    assert abs(shape.bow) < 1e-12 and abs(shape.s) < 1e-12 and shape.residual < 1e-12
    assert shape.n_columns == X.size and shape.half_span == pytest.approx(0.116)


@pytest.mark.parametrize("bow, s", [(0.004, 0.0), (0.0, -0.003), (-0.002, 0.005)])
def test_the_bow_and_the_s_are_the_p2_and_p3_coefficients(bow, s):
    u = X / 0.116
    y = 0.7 * X + 0.02 + legendre.legval(u, [0.0, 0.0, bow, s])
    shape = surface_shape(X, y)
    assert shape.bow == pytest.approx(bow, abs=1e-12) and shape.s == pytest.approx(s, abs=1e-12)
    line = np.polyval(np.polyfit(X, y, 1), X)
    assert shape.residual == pytest.approx(math.sqrt(np.mean((y - line) ** 2)))
    assert shape.residual > 0.2 * max(abs(bow), abs(s))


def test_the_signs_of_the_s_and_the_bow():
    # steep in the middle, flat at both ends, rising towards +x: negative S, no bow (odd)
    shape = surface_shape(X, 0.1 * np.tanh(X / 0.05))
    assert shape.s < -0.005 and abs(shape.bow) < 1e-12
    # flatter in the middle than at the ends: positive S
    assert surface_shape(X, 0.5 * X + 300 * X**3).s > 0.005
    # the S's sign is tied to +x: the same S on a surface falling towards +x reads positive
    assert surface_shape(X, -0.1 * np.tanh(X / 0.05)).s > 0.005
    # a hollow surface (ends above the middle) has a positive bow, a bulging one a negative
    assert surface_shape(X, 0.6 * X + 2.0 * X**2).bow > 0.005
    assert surface_shape(X, 0.6 * X - 2.0 * X**2).bow < -0.005


def test_the_polynomials_are_centred_on_the_axis():
    # columns missing at the lower end: the argument is still x / max|x|, and a cubic is recovered whole
    x = X[X > -0.06]
    y = 0.5 * x + legendre.legval(x / 0.116, [0.01, 0.0, 0.003, -0.002])
    shape = surface_shape(x, y)
    assert shape.half_span == pytest.approx(0.116)
    assert shape.bow == pytest.approx(0.003, abs=1e-12) and shape.s == pytest.approx(-0.002, abs=1e-12)


def test_the_side_columns_and_the_largest_step():
    # a jump of 0.1 m between two neighbouring columns on the lower side; the pipe's gap is no step
    y = 0.5 * X - 0.1 * (X < -0.09)
    shape = surface_shape(X, y)
    assert shape.largest_step == pytest.approx(0.1 + 0.5 * 0.008)
    assert surface_shape(X, 0.5 * X).largest_step == pytest.approx(0.5 * 0.008)  # not across the 0.056 m gap
    assert shape.side_columns == int(np.sum(X > 0)) == int(np.sum(X < 0))
    assert surface_shape(X[X < 0.03], 0.5 * X[X < 0.03]).side_columns == 1  # one column right of the axis


def test_columns_near_the_axis_can_be_left_out():
    y = 0.5 * X + 0.004 * np.exp(-(X / 0.03) ** 2)  # a bump over the pipe
    near, far = surface_shape(X, y), surface_shape(X, y, min_abs_x=0.06)
    assert far.n_columns == int(np.sum(np.abs(X) >= 0.06)) < near.n_columns
    assert far.residual < near.residual


def test_too_few_columns_or_no_fit():
    with pytest.raises(ConfigError, match=f"at least {MIN_COLUMNS} columns, got 4"):
        surface_shape(X[:4], X[:4])
    with pytest.raises(ConfigError, match="differ in length"):
        surface_shape(X, X[:-1])
    y = 0.5 * X
    y[:-4] = np.nan
    with pytest.raises(ConfigError, match="got 4"):
        surface_shape(X, y)
    with pytest.raises(ConfigError, match="more than one x"):
        surface_shape(np.full(6, 0.05), np.arange(6.0))
    assert shape_of_repose({"angle": None, "error": "only 2 columns"}) is None
    assert shape_of_repose({"angle": 30.0, "slope": 0.6, "intercept": 0.0}) is None
    assert shape_of_repose({"angle": 30.0, "x": list(X[:3]), "y_surface": list(X[:3])}) is None
    assert shape_of_repose({"angle": 30.0, "x": list(X), "y_surface": list(0.5 * X)}).n_columns == X.size


# ---------------------------------------------------------------- the outline of the flow
RD, CELL, RP = 0.2, 0.008, 0.04


def _stream_over_a_cavity():
    """A section map whose material tops out at y = 0.6 x + 0.02 everywhere, but whose downhill
    side (x < -0.06) is a dilute stream (solid fraction 0.15, a quarter of the bed's 0.6) 56 mm
    thick over a 24 mm cavity over the dense bed: the half-bulk surface is the bed's, 80 mm under
    the material's top there."""
    from drumlig.analyse.fields.section import SectionField

    c = SectionField(RD, CELL, (0.0, 0.1)).centres
    X, Y = np.meshgrid(c, c, indexing="ij")
    top = 0.6 * X + 0.02
    sf = np.where(Y < top, 0.6, 0.0)
    downhill = X < -0.06
    sf = np.where(downhill & (Y < top) & (Y >= top - 0.056), 0.15, sf)
    sf = np.where(downhill & (Y < top - 0.056) & (Y >= top - 0.08), 0.0, sf)
    sf = np.where((np.hypot(X, Y) < RP) | (np.hypot(X, Y) > RD), 0.0, sf)
    df = pd.DataFrame({"x": X.ravel(), "y": Y.ravel(), "solid_fraction": sf.ravel()})
    return c, sf, df


def test_a_section_table_gives_back_its_grid_exactly(tmp_path):
    from drumlig.analyse.fields.section import fit_free_surface, solid_fraction_grid

    c, sf, df = _stream_over_a_cavity()
    df.sample(frac=1.0, random_state=3).to_csv(tmp_path / "section.csv", index=False)  # rows in any order
    grid, centres, cell = solid_fraction_grid(pd.read_csv(tmp_path / "section.csv"))
    assert np.array_equal(grid, sf) and np.array_equal(centres, c) and cell == CELL
    # the same columns as the map it was written from, the pipe's shadow edge falling on a column's centre
    a, b = (fit_free_surface(g, cc, CELL, RD, RP) for g, cc in ((sf, c), (grid, centres)))
    assert np.array_equal(a.x, b.x) and np.array_equal(a.y_surface, b.y_surface) and a.bulk == b.bulk
    assert np.any(np.isclose(np.abs(a.x), RP + CELL / 2))
    from drumlig.errors import AnalysisError

    with pytest.raises(AnalysisError, match="not a square grid"):
        solid_fraction_grid(df.iloc[:-1])
    with pytest.raises(AnalysisError, match="not a square grid"):
        solid_fraction_grid(df.assign(y=df["y"] + 1e-3))  # y centres not x's
    with pytest.raises(AnalysisError, match="1 cell"):
        solid_fraction_grid(df.assign(solid_fraction=df["solid_fraction"].where(df.index != 7)))


def test_the_outline_at_half_the_bulk_is_the_repose_surface_on_any_cell(tmp_path):
    # a cell that is no round number (2 r_mean of 2.12 mm beads), the pipe's shadow edge on a column's
    # centre: given the analysis's cell, a map read back from its file keeps the fit's columns exactly
    from drumlig.analyse.fields.section import SectionField, fit_free_surface
    from drumlig.analyse.surface import outline_of_map

    cell = 2 * 0.00212  # one where the centres' mean spacing differs from the cell in its last bit
    field = SectionField(RD, cell, (0.0, 0.1))
    c = field.centres
    rp = float(c[c > 0.03][0]) - cell / 2  # the pipe's radius plus half a cell is a column's centre
    X, Y = np.meshgrid(c, c, indexing="ij")
    sf = np.where((Y < 0.6 * X + 0.02) & (np.hypot(X, Y) < RD) & (np.hypot(X, Y) > rp), 0.6, 0.0)
    repose = fit_free_surface(sf, c, cell, RD, rp).as_dict()
    pd.DataFrame({"x": X.ravel(), "y": Y.ravel(), "solid_fraction": sf.ravel()}).to_csv(tmp_path / "s.csv", index=False)
    again = outline_of_map(pd.read_csv(tmp_path / "s.csv"), repose, RD, rp, threshold=0.5, cell_size=cell)
    assert np.array_equal(again["x"], repose["x"]) and np.array_equal(again["y_surface"], repose["y_surface"])
    assert again["angle"] == repose["angle"]


def test_the_outline_follows_a_dilute_stream_the_half_bulk_surface_drops_under():
    from drumlig.analyse.fields.section import fit_free_surface
    from drumlig.analyse.surface import OUTLINE_THRESHOLD, outline_of_map

    c, sf, df = _stream_over_a_cavity()
    repose = fit_free_surface(sf, c, CELL, RD, RP).as_dict()
    half = shape_of_repose(repose)
    assert repose["bulk"] == pytest.approx(0.6)
    assert half.largest_step > 0.07  # the dense bed under the stream, 80 mm below the top
    outline = outline_of_map(df, repose, RD, RP)
    assert outline["threshold_fraction"] == OUTLINE_THRESHOLD and outline["bulk"] == repose["bulk"]
    x, y = np.asarray(outline["x"]), np.asarray(outline["y_surface"])
    assert np.array_equal(x, repose["x"])  # the same columns
    assert np.all(np.abs(y - (0.6 * x + 0.02)) < CELL)  # the material's top, within a cell
    assert outline["angle"] == pytest.approx(math.degrees(math.atan(0.6)), abs=0.5)
    assert repose["angle"] > outline["angle"] + 5  # the half-bulk line joins the top to the bed
    assert shape_of_repose(outline).largest_step < 0.6 * CELL + CELL
    # at half the bulk the outline is the repose fit's surface again
    same = outline_of_map(df, repose, RD, RP, threshold=0.5)
    assert np.array_equal(same["y_surface"], repose["y_surface"])
    # the gap between the two: the stream's 80 mm (within a cell) here, nothing at half the bulk
    from drumlig.analyse.surface import outline_gap

    assert outline_gap(outline, repose) == pytest.approx(0.08, abs=CELL)
    assert outline_gap(same, repose) == 0.0
    assert math.isnan(outline_gap(None, repose)) and math.isnan(outline_gap(outline, {"angle": None}))


def test_the_outline_needs_a_repose_fit_and_a_fraction():
    from drumlig.analyse.surface import outline_of_map

    _, _, df = _stream_over_a_cavity()
    assert outline_of_map(df, {"angle": None, "error": "too few"}, RD, RP) is None
    few = outline_of_map(df.assign(solid_fraction=0.0), {"angle": 30.0, "bulk": 0.6}, RD, RP)
    assert few["angle"] is None and "columns" in few["error"]
    for bad in (0.0, 1.0, -0.1):
        with pytest.raises(ConfigError, match="outline_threshold must lie strictly between 0 and 1"):
            outline_of_map(df, {"angle": 30.0, "bulk": 0.6}, RD, RP, threshold=bad)
