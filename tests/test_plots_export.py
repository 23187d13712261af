"""Figures return populated Axes and write PNGs; VTK files read back with the expected content."""

from __future__ import annotations

import subprocess
import sys

import meshio
import numpy as np
import pandas as pd
import pytest
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection, PathCollection
from matplotlib.figure import Figure
from matplotlib.quiver import Quiver

from drumlig.analyse import export, plots
from drumlig.errors import AnalysisError, ConfigError
from drumlig.analyse.zones import zone_metrics

N = 20
THETA = 18.0 * np.arange(N) + 9.0
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def ring_profile(seed: int = 0, depleted=(8, 9, 10)) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    k = np.arange(N)
    speed = 0.05 + 0.3 * np.exp(-((THETA - 140.0) / 40.0) ** 2) + 0.01 * rng.random(N)
    pack = np.where(THETA < 180.0, 0.4, 0.55)
    count = np.full(N, 30)
    for b in depleted:
        pack[b], count[b], speed[b] = 0.0, 0, np.nan
    v = np.where(THETA < 180.0, 0.5, -0.1)
    v[count == 0] = np.nan
    return pd.DataFrame({
        "bin": k, "theta_lo": 18.0 * k, "theta_hi": 18.0 * (k + 1), "theta_mid": THETA,
        "speed_scaled": speed, "speed_scaled_std": 0.02, "v_theta": v, "v_theta_std": 0.01,
        "packing": pack, "packing_std": 0.03, "count": count, "n_revolutions": 3, "n_frames": 60,
    })


def section_df(drum_radius=0.2, n=16, drop_empty=False) -> pd.DataFrame:
    h = 2 * drum_radius / n
    c = -drum_radius + h * (np.arange(n) + 0.5)
    x, y = np.meshgrid(c, c)
    x, y = x.ravel(), y.ravel()
    inside = (np.hypot(x, y) < drum_radius) & (y < 0.05)
    vx, vy = -y * 2.0, x * 2.0  # solid-body rotation, omega = 2 rad/s
    df = pd.DataFrame({
        "x": x, "y": y, "vx": np.where(inside, vx, np.nan), "vy": np.where(inside, vy, np.nan),
        "speed": np.where(inside, np.hypot(vx, vy), np.nan), "count": np.where(inside, 5, 0),
        "solid_fraction": np.where(inside, 0.55, 0.0),
    })
    return df[df["count"] > 0].reset_index(drop=True) if drop_empty else df


def summary() -> pd.DataFrame:
    rows = []
    for ratio in (10 / 3, 10.0):
        for fr in (0.0224, 0.0894, 0.201, 0.357):
            for beta in (-1.0, 0.0, 1.0, 2.0):
                regime = "MU" if beta > 0.5 else ("BF" if beta > -0.5 else "MD")
                rows.append({"run": f"r{len(rows)}", "froude": fr, "rpm": 10.0, "beta": beta, "ratio": ratio,
                             "regime": regime, "zone1_peak": 0.3 + 0.05 * beta, "zone1_angle": 135.0,
                             "zone2_peak": 0.05 + 0.1 * fr, "zone2_angle": 315.0, "zone3_extent": 18.0 * (1 - beta)})
    return pd.DataFrame(rows)


def assert_png(path):
    data = path.read_bytes()
    assert len(data) > 1000
    assert data[:8] == PNG_MAGIC


# --------------------------------------------------------------------------- plots


def test_plot_ring_profiles_axes_and_png(tmp_path):
    prof = ring_profile()
    ax = plots.plot_ring_profiles(prof)
    assert isinstance(ax, Axes)
    pax = ax.drumlig_packing_ax
    assert pax is not ax and pax in ax.figure.axes
    assert len(ax.containers) == 1 and len(pax.containers) == 1  # one errorbar each
    speed_line = ax.containers[0].lines[0]
    np.testing.assert_allclose(speed_line.get_xdata(), THETA)
    assert np.isnan(speed_line.get_ydata()[8])  # empty bin leaves a gap, not a zero
    assert ax.containers[0].has_yerr
    assert len(ax.patches) == 0  # no zone shading without zones
    assert ax.get_xlim() == (0.0, 360.0)
    out = plots.save(ax, tmp_path / "fig4.png")
    assert_png(out)


def _span_x(patch):
    x = patch.get_xy()[:, 0] if hasattr(patch, "get_xy") and np.ndim(patch.get_xy()) == 2 else None
    if x is None:  # Rectangle
        return (patch.get_x(), patch.get_x() + patch.get_width())
    return (float(x.min()), float(x.max()))


def test_plot_ring_profiles_zone_shading():
    prof = ring_profile(depleted=(19, 0, 1))  # zone III wraps through 0
    zm = zone_metrics(prof)
    assert zm.zone3_runs == ((342.0, 36.0, 54.0),)
    ax = plots.plot_ring_profiles(prof, zones=zm)
    # zone I bins 2..9: 1 span; zone II bins 10..18: 1 span; zone III (342 -> 36): 2 spans
    assert len(ax.patches) == 4
    spans = sorted(_span_x(p) for p in ax.patches)
    assert spans == [(0.0, 36.0), (36.0, 180.0), (180.0, 342.0), (342.0, 360.0)]
    labels = ax.get_legend_handles_labels()[1]
    assert {"zone I", "zone II", "zone III"} <= set(labels)


def test_plot_ring_profiles_zone2_wraps():
    prof = ring_profile(depleted=(8, 9, 10))
    ax = plots.plot_ring_profiles(prof, zones=zone_metrics(prof))
    spans = sorted(_span_x(p) for p in ax.patches)
    # zone II = front bin 0 and bins 11..19; zone I = bins 1..7; zone III = bins 8..10
    assert spans == [(0.0, 18.0), (18.0, 144.0), (144.0, 198.0), (198.0, 360.0)]


def test_plot_ring_profiles_on_given_axes():
    fig, ax0 = plots.new_figure()
    ax = plots.plot_ring_profiles(ring_profile(), ax=ax0)
    assert ax is ax0
    assert len(fig.axes) == 2


def test_plot_section_map_quiver(tmp_path):
    df = section_df()
    empty = df["count"] == 0
    df.loc[empty, ["vx", "vy", "speed"]] = 0.0  # empty cells may carry zeros instead of NaN
    n_occupied = int((~empty).sum())
    assert 0 < n_occupied < len(df)
    ax = plots.plot_section_map(df, 0.2, 0.02)
    quivers = [c for c in ax.collections if isinstance(c, Quiver)]
    assert len(quivers) == 1
    assert quivers[0].N == n_occupied  # empty cells are left out
    assert len(ax.patches) == 2  # drum and pipe circles
    radii = sorted(p.get_radius() for p in ax.patches)
    assert radii == [0.02, 0.2]
    assert ax.get_aspect() == 1.0
    assert len(ax.figure.axes) == 2  # the map and its colour bar
    assert_png(plots.save(ax.figure, tmp_path / "map.png"))


def test_plot_section_map_draws_the_surfaces_it_is_given(tmp_path):
    x = np.linspace(-0.1, 0.1, 9)
    surfaces = {"surface (half the bulk): 40.0 deg": (x, 0.8 * x), "outline: 31.0 deg": (x, 0.6 * x + 0.01)}
    ax = plots.plot_section_map(section_df(), 0.2, 0.02, surfaces=surfaces)
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    assert set(lines) == set(surfaces)
    assert np.allclose(lines["outline: 31.0 deg"].get_ydata(), 0.6 * x + 0.01)
    assert [t.get_text() for t in ax.get_legend().get_texts()] == list(surfaces)
    assert plots.plot_section_map(section_df(), 0.2, 0.02).get_legend() is None  # none asked, no legend
    with pytest.raises(ConfigError, match="at most 4 surfaces"):
        plots.plot_section_map(section_df(), 0.2, 0.02, surfaces={f"s{i}": (x, x) for i in range(5)})
    assert_png(plots.save(ax.figure, tmp_path / "surfaces.png"))


def test_plot_section_map_stream(tmp_path):
    ax = plots.plot_section_map(section_df(drop_empty=True), 0.2, 0.04, kind="stream", colorbar=False)
    assert any(isinstance(c, LineCollection) for c in ax.collections)
    assert not any(isinstance(c, Quiver) for c in ax.collections)
    assert len(ax.figure.axes) == 1
    assert_png(plots.save(ax, tmp_path / "stream.png"))


def test_plot_section_map_rejects_bad_radii():
    with pytest.raises(ConfigError):
        plots.plot_section_map(section_df(), 0.2, 0.3)


def test_plot_profiles_across(tmp_path):
    profiles = {f"Fr={fr}": ring_profile(i) for i, fr in enumerate((0.02, 0.13, 0.27))}
    ax = plots.plot_profiles_across(profiles, "packing")
    assert len(ax.containers) == 3
    assert ax.get_legend_handles_labels()[1] == ["Fr=0.02", "Fr=0.13", "Fr=0.27"]
    np.testing.assert_allclose(ax.containers[1].lines[0].get_ydata(), profiles["Fr=0.13"]["packing"])
    assert_png(plots.save(ax, tmp_path / "fig9.png"))
    with pytest.raises(ConfigError):
        plots.plot_profiles_across(profiles, "temperature")


def test_plot_zone_trend(tmp_path):
    s = summary()
    one = s[np.isclose(s["ratio"], 10.0)]
    ax = plots.plot_zone_trend(one, x="froude", y="zone2_peak", hue="beta")
    assert len(ax.containers) == 4  # one line per beta
    assert ax.get_xscale() == "log"
    line = ax.containers[0].lines[0]
    np.testing.assert_allclose(line.get_xdata(), [0.0224, 0.0894, 0.201, 0.357])  # sorted by x
    ax2 = plots.plot_zone_trend(one[one["froude"] == 0.0224], x="beta", y="zone1_peak", hue=None)
    assert len(ax2.containers) == 1 and ax2.get_xscale() == "linear"
    assert_png(plots.save(ax, tmp_path / "fig6.png"))


def test_plot_bed_behaviour(tmp_path):
    s = summary()
    ax = plots.plot_bed_behaviour(s, ratio=10.0)
    cols = [c for c in ax.collections if isinstance(c, PathCollection)]
    assert len(cols) == 3  # MU, BF, MD
    n_points = sum(len(c.get_offsets()) for c in cols)
    assert n_points == 16
    colours = {tuple(np.round(c.get_facecolor()[0], 3)) for c in cols}
    assert len(colours) == 3
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend == ["Monoflow-up (MU)", "Biflow (BF)", "Monoflow-down (MD)"]
    # both ratios on one panel: regime markers + one outline per ratio, dodged apart
    ax2 = plots.plot_bed_behaviour(s)
    cols2 = [c for c in ax2.collections if isinstance(c, PathCollection)]
    assert len(cols2) == 2 * 3 * 2
    xs = np.concatenate([c.get_offsets()[:, 0] for c in cols2])
    assert len(np.unique(np.round(xs, 6))) == 8  # 4 Froude numbers x 2 ratio offsets
    assert_png(plots.save(ax2, tmp_path / "fig3.png"))
    fig = plots.plot_bed_behaviour_panels(s)
    assert isinstance(fig, Figure) and len(fig.axes) == 2
    with pytest.raises(AnalysisError):
        plots.plot_bed_behaviour(s, ratio=15.0)


def test_plot_bed_behaviour_marks_missing_calls():
    s = summary()
    s.loc[0, "regime"] = None
    ax = plots.plot_bed_behaviour(s, ratio=s.loc[0, "ratio"])
    cols = [c for c in ax.collections if isinstance(c, PathCollection)]
    assert len(cols) == 4
    assert "no call" in [t.get_text() for t in ax.get_legend().get_texts()]


def test_plot_bed_behaviour_draws_uncertain_calls_hollow():
    s = summary()
    s["uncertain"] = False
    first = s.index[np.isclose(s["ratio"], 10.0)][0]
    s.loc[first, "uncertain"] = True
    ax = plots.plot_bed_behaviour(s, ratio=10.0)
    cols = [c for c in ax.collections if isinstance(c, PathCollection)]
    assert len(cols) == 4 and sum(len(c.get_offsets()) for c in cols) == 16
    hollow = [c for c in cols if len(c.get_facecolor()) == 0]
    assert len(hollow) == 1 and len(hollow[0].get_offsets()) == 1
    assert "uncertain call (hollow)" in [t.get_text() for t in ax.get_legend().get_texts()]


def test_plot_section_panel(tmp_path):
    maps = {(0.0, 10 / 3): section_df(), (0.0, 10.0): section_df(), (-0.5, 10.0): section_df(drop_empty=True)}
    fig = plots.plot_section_panel(maps, 0.2)
    assert isinstance(fig, Figure)
    grid = [a for a in fig.axes if a.get_label() != "<colorbar>"]
    assert len(grid) == 4  # 2 betas x 2 ratios
    visible = [a for a in grid if a.axison]
    assert len(visible) == 3  # (-0.5, 10/3) is blank
    titles = {a.get_title() for a in visible}
    assert r"$\beta$=0, $R_d/R_p$=10/3" in titles
    assert len(fig.axes) == 5  # one shared colour bar
    assert_png(plots.save(fig, tmp_path / "appendix.png"))


def test_ratio_label():
    assert plots.ratio_label(10 / 3) == "10/3"
    assert plots.ratio_label(15.0) == "15"


def test_save_rejects_other_objects(tmp_path):
    with pytest.raises(ConfigError):
        plots.save("not a figure", tmp_path / "x.png")


def test_no_pyplot_figures_left_open():
    code = ("import sys, drumlig.analyse.plots as p, pandas as pd, numpy as np;"
            "print('matplotlib.pyplot' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


# --------------------------------------------------------------------------- export


@pytest.mark.parametrize("suffix", [".vtu", ".vtk"])
def test_particles_round_trip(tmp_path, suffix):
    rng = np.random.default_rng(1)
    pos = rng.random((7, 3))
    rad = 0.004 * (1 + 0.1 * rng.random(7))
    vel = rng.normal(size=(7, 3))
    ids = np.arange(100, 107)
    path = export.write_particles_vtk(tmp_path / f"p{suffix}", pos, rad, vel, {"id": ids, "type": np.ones(7, int)})
    m = meshio.read(path)
    assert len(m.points) == 7
    assert m.cells[0].type == "vertex" and len(m.cells[0].data) == 7
    np.testing.assert_allclose(m.points, pos)
    np.testing.assert_allclose(m.point_data["radius"], rad)
    np.testing.assert_allclose(m.point_data["velocity"], vel)
    np.testing.assert_allclose(m.point_data["speed"], np.linalg.norm(vel, axis=1))
    np.testing.assert_array_equal(m.point_data["id"].ravel(), ids)


def test_particles_without_velocity(tmp_path):
    path = export.write_particles_vtk(tmp_path / "p.vtu", np.zeros((3, 3)), np.ones(3))
    m = meshio.read(path)
    assert set(m.point_data) == {"radius"}


@pytest.mark.parametrize("bad", [
    dict(positions=np.zeros((3, 2)), radii=np.ones(3)),
    dict(positions=np.zeros((3, 3)), radii=np.ones(4)),
    dict(positions=np.zeros((3, 3)), radii=np.ones(3), velocities=np.zeros((2, 3))),
    dict(positions=np.zeros((3, 3)), radii=np.ones(3), extra={"radius": np.ones(3)}),
    dict(positions=np.zeros((3, 3)), radii=np.ones(3), extra={"id": np.ones(5)}),
    dict(positions=np.zeros((0, 3)), radii=np.ones(0)),
])
def test_particles_bad_input(tmp_path, bad):
    with pytest.raises(ConfigError):
        export.write_particles_vtk(tmp_path / "p.vtu", **bad)


def test_bad_suffix(tmp_path):
    with pytest.raises(ConfigError, match="vtu"):
        export.write_particles_vtk(tmp_path / "p.csv", np.zeros((1, 3)), np.ones(1))


def _hex_volume(pts):
    """Volume of a (possibly curved-edge) hexahedron via 6 tetrahedra sharing node 0."""
    tets = [(0, 1, 2, 6), (0, 2, 3, 6), (0, 3, 7, 6), (0, 7, 4, 6), (0, 4, 5, 6), (0, 5, 1, 6)]
    vol = 0.0
    for a, b, c, d in tets:
        vol += np.dot(pts[b] - pts[a], np.cross(pts[c] - pts[a], pts[d] - pts[a])) / 6.0
    return vol


@pytest.mark.parametrize("sub", [1, 3])
def test_ring_round_trip(tmp_path, sub):
    prof = ring_profile()
    rp, w, length = 0.02, 0.008, 0.16
    path = export.write_ring_vtk(tmp_path / "ring.vtu", prof, rp, w, length, subdivisions=sub)
    m = meshio.read(path)
    assert [c.type for c in m.cells] == ["hexahedron"]
    hexes = m.cells[0].data
    assert hexes.shape == (N * sub, 8)
    for name in ("speed_scaled", "packing", "v_theta", "bin", "count"):
        assert len(m.cell_data[name][0]) == N * sub
    np.testing.assert_allclose(m.cell_data["packing"][0], np.repeat(prof["packing"], sub))
    np.testing.assert_array_equal(m.cell_data["bin"][0], np.repeat(np.arange(N), sub))
    assert np.isnan(m.cell_data["speed_scaled"][0][8 * sub])
    rho = np.hypot(m.points[:, 0], m.points[:, 1])
    assert rho.min() == pytest.approx(rp) and rho.max() == pytest.approx(rp + w)
    assert m.points[:, 2].min() == pytest.approx(-length / 2) and m.points[:, 2].max() == pytest.approx(length / 2)
    vols = np.array([_hex_volume(m.points[h]) for h in hexes])
    assert np.all(vols > 0)  # VTK node order gives positive volumes
    exact = np.pi * ((rp + w) ** 2 - rp ** 2) * length  # chords make the polygon ring a bit smaller
    assert 0.95 * exact < vols.sum() <= exact
    # the cells of bin 5 lie inside its angular range
    centre = m.points[hexes[5 * sub]].mean(axis=0)
    ang = np.degrees(np.arctan2(centre[1], centre[0])) % 360
    assert 90.0 <= ang < 108.0


def test_ring_bad_geometry(tmp_path):
    with pytest.raises(ConfigError):
        export.write_ring_vtk(tmp_path / "r.vtu", ring_profile(), 0.02, -0.008, 0.16)
    with pytest.raises(ConfigError):
        export.write_ring_vtk(tmp_path / "r.vtu", ring_profile(), 0.02, 0.008, 0.16, subdivisions=0)
    with pytest.raises(AnalysisError):
        export.write_ring_vtk(tmp_path / "r.vtu", ring_profile().drop(columns=["packing"]), 0.02, 0.008, 0.16)


@pytest.mark.parametrize("drop_empty", [False, True])
def test_section_round_trip(tmp_path, drop_empty):
    df = section_df(n=10, drop_empty=drop_empty)
    path = export.write_section_vtk(tmp_path / "sec.vtk", df, z=0.08)
    m = meshio.read(path)
    assert [c.type for c in m.cells] == ["quad"]
    quads = m.cells[0].data
    assert len(quads) == len(df)
    h = 0.04
    # full (nx+1)(ny+1) node lattice of the bounding grid
    nx = int(round((df["x"].max() - df["x"].min()) / h)) + 1
    ny = int(round((df["y"].max() - df["y"].min()) / h)) + 1
    assert len(m.points) == (nx + 1) * (ny + 1)
    np.testing.assert_allclose(m.points[:, 2], 0.08)
    centres = m.points[quads].mean(axis=1)
    np.testing.assert_allclose(centres[:, :2], df[["x", "y"]].to_numpy(), atol=1e-12)
    np.testing.assert_allclose(m.cell_data["speed"][0], df["speed"])
    np.testing.assert_allclose(m.cell_data["velocity"][0][:, :2], df[["vx", "vy"]].to_numpy())
    # cell edges are h long
    edge = np.linalg.norm(m.points[quads[:, 1]] - m.points[quads[:, 0]], axis=1)
    np.testing.assert_allclose(edge, h)


def test_section_irregular_grid_raises(tmp_path):
    df = section_df(n=6)
    df.loc[0, "x"] += 0.013
    with pytest.raises(AnalysisError, match="regular grid"):
        export.write_section_vtk(tmp_path / "s.vtu", df)


def test_section_single_column_needs_cell_size(tmp_path):
    df = pd.DataFrame({"x": [0.0, 0.0], "y": [0.0, 0.01], "vx": [1.0, 2.0], "vy": [0.0, 0.0],
                       "speed": [1.0, 2.0], "count": [1, 1], "solid_fraction": [0.5, 0.5]})
    with pytest.raises(ConfigError, match="cell_size"):
        export.write_section_vtk(tmp_path / "s.vtu", df)
    m = meshio.read(export.write_section_vtk(tmp_path / "s.vtu", df, cell_size=(0.01, 0.01)))
    assert len(m.cells[0].data) == 2
