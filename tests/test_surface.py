"""The free surface's shape: Legendre coefficients of known surfaces, exactly."""

import math

import numpy as np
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


def test_an_s_steeper_in_the_middle_is_negative():
    y = 0.1 * np.tanh(X / 0.05)  # steep in the middle, flat at both ends
    shape = surface_shape(X, y)
    assert shape.s < 0 and abs(shape.bow) < 1e-12  # odd: no bow


def test_the_span_is_the_columns_own_not_the_origin():
    # a span off the axis: its middle is where P2 is symmetric about
    x = np.linspace(0.02, 0.1, 11)
    u = (x - 0.06) / 0.04
    assert surface_shape(x, legendre.legval(u, [0, 0, 0.003])).bow == pytest.approx(0.003)


def test_too_few_columns_or_no_fit():
    with pytest.raises(ConfigError, match=f"at least {MIN_COLUMNS} columns, got 4"):
        surface_shape(X[:4], X[:4])
    with pytest.raises(ConfigError, match="differ in length"):
        surface_shape(X, X[:-1])
    y = 0.5 * X
    y[:-4] = np.nan
    with pytest.raises(ConfigError, match="got 4"):
        surface_shape(X, y)
    assert shape_of_repose({"angle": None, "error": "only 2 columns"}) is None
    assert shape_of_repose({"angle": 30.0, "x": list(X[:3]), "y_surface": list(X[:3])}) is None
    assert shape_of_repose({"angle": 30.0, "x": list(X), "y_surface": list(0.5 * X)}).n_columns == X.size
