"""drumlig.analyse.per_run: the whole chain on a real run, and its orchestration on synthetic dumps."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import struct
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from drumlig.analyse import per_run as analysis
from drumlig.files import plain
from drumlig.layout import ANALYSIS_FILES
from drumlig.analyse.layer import LayerOptions
from conftest import section_map
from drumlig.analyse.options import AnalysisOptions
from drumlig.analyse.per_run import analyse_run
from drumlig.analyse.study import analyse_runs
from drumlig.cli import _echo_run, main, parse_length
from drumlig.errors import AnalysisError, ConfigError
from drumlig.analyse.regime import RegimeOptions
from drumlig.analyse.zones import ZoneOptions
from drumlig.render.scene import Fill, small_scene
from drumlig.render.record import RunRecord
from drumlig.render.folder import render_run

G = 9.81
COLUMNS = ("id", "type", "x", "y", "z", "vx", "vy", "vz", "radius")


# ------------------------------------------------------------------------ synthetic runs


def write_frame(path: Path, timestep: int, data: np.ndarray, box) -> None:
    """One frame in LIGGGHTS' binary dump layout (one chunk)."""
    n, ncols = data.shape
    head = struct.pack("<qqi6i", timestep, n, 0, *([1] * 6)) + np.asarray(box, "<f8").tobytes()
    body = struct.pack("<ii", ncols, 1) + struct.pack("<i", n * ncols) + np.ascontiguousarray(data, "<f8").tobytes()
    path.write_bytes(head + body)


def lattice_bed(rec: RunRecord) -> np.ndarray:
    """Touching spheres of the mean radius on a cubic lattice filling the drum below h0, (N, 3)."""
    d, g = rec.derived, rec.inputs["geometry"]
    r, rp, rd, length = d.radius_mean, d.pipe_radius, g["drum_radius"], g["drum_length"]
    a = 2 * r
    ax = np.arange(-rd, rd, a) + 0.5 * a
    az = np.arange(r, length - r + 1e-12, a)
    p = np.stack(np.meshgrid(ax, ax, az, indexing="ij"), -1).reshape(-1, 3)
    rho = np.hypot(p[:, 0], p[:, 1])
    return p[(rho > rp + r) & (rho < rd - r) & (p[:, 1] < d.h0)]


def rigid_columns(pos: np.ndarray, omega: float, radius: float) -> np.ndarray:
    """Dump columns of a rigid rotation at ``omega`` about +z: v = omega x r."""
    n = len(pos)
    vel = omega * np.column_stack([-pos[:, 1], pos[:, 0], np.zeros(n)])
    return np.column_stack([np.arange(1, n + 1), np.ones(n), pos, vel, np.full(n, radius)])


def fake_run(root: Path, mesh_cache: Path, *, beta: float = 0.5, revolutions: float = 2.0, name: str | None = None,
             spin=lambda rev: 1.0) -> Path:
    """A rendered small-scene run whose dumps are a rigid rotation of a lattice bed.

    ``spin(rev)`` scales omega in revolution ``rev`` (so revolutions can be told apart).
    Ring frames every ``ring_dump_every`` steps and full frames every ``full_dump_every`` up to
    ``revolutions`` periods plus three ring intervals (an incomplete revolution at the end).
    """
    run = render_run(small_scene(fill=Fill(beta=beta)), root, name=name, mesh_cache=mesh_cache)
    rec = RunRecord.load(run)
    d = rec.derived
    pos = lattice_bed(rec)
    rho = np.hypot(pos[:, 0], pos[:, 1])
    ring_zone = (rho > d.ring_dump_inner) & (rho < d.ring_dump_outer)
    spr, last = d.steps_per_revolution, int(revolutions * d.steps_per_revolution) + 3 * d.ring_dump_every
    box = np.asarray(d.box, float).ravel()
    for kind, every, sel in (("ring", d.ring_dump_every, ring_zone), ("full", d.full_dump_every, slice(None))):
        for ts in range(0, last + 1, every):
            cols = rigid_columns(pos, d.omega * spin(ts // spr), d.radius_mean)
            write_frame(run / "dumps" / f"{kind}_{ts}.bin", ts, cols[sel], box)
    return run


def ring_mean_rho(rec: RunRecord, n_bins: int = 20) -> np.ndarray:
    """Mean rho of the lattice centres in each ring bin (the expected v_theta / omega)."""
    d = rec.derived
    pos = lattice_bed(rec)
    rho = np.hypot(pos[:, 0], pos[:, 1])
    inside = (rho >= d.ring_inner) & (rho < d.ring_outer)
    theta = np.degrees(np.arctan2(pos[:, 1], pos[:, 0])) % 360
    k = np.floor(theta / (360 / n_bins)).astype(int)
    out = np.full(n_bins, np.nan)
    for b in range(n_bins):
        m = inside & (k == b)
        if m.any():
            out[b] = rho[m].mean()
    return out


@pytest.fixture
def count_compute(monkeypatch):
    """Count the frame passes (recomputations) of analyse_run."""
    calls = []
    real = analysis._compute

    def counting(*args, **kwargs):
        calls.append(args[0].path)
        return real(*args, **kwargs)

    monkeypatch.setattr(analysis, "_compute", counting)
    return calls


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory, mesh_cache) -> Path:
    """Rigid rotation, omega in revolution 0 and 2 omega in revolution 1."""
    return fake_run(tmp_path_factory.mktemp("synthetic"), mesh_cache, spin=lambda rev: 1.0 + rev)


# ------------------------------------------------------------------------ the real run


@pytest.fixture(scope="module")
def real(small_run, tmp_path_factory) -> Path:
    """A copy of the session's small run (its folder stays untouched for other tests)."""
    dest = tmp_path_factory.mktemp("real") / small_run.name
    shutil.copytree(small_run, dest)
    return dest


def test_whole_chain_on_the_small_run(real):
    frames = []
    # forced: the cache test may have analysed this run first (the order is the scheduler's)
    result = analyse_run(real, force=True, progress=lambda done, total: frames.append((done, total)))
    out = real / "analysis"
    for name in ANALYSIS_FILES.values():
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    rec = RunRecord.load(real)
    d = rec.derived
    assert frames[-1][0] == frames[-1][1] == len(result.record["frames_used"]["ring"]) + len(result.record["frames_used"]["full"])

    prof = pd.read_csv(out / "ring_profile.csv")
    assert len(prof) == 20 and prof["n_revolutions"].iloc[0] == 1
    # the single frame at the run's last step would start a revolution of its own: it is not used
    assert prof["n_frames"].iloc[0] >= 30
    pk = prof["packing"].to_numpy()
    assert np.all((pk >= 0) & (pk <= 0.75))
    well = prof["count"] >= 0.5 * prof["count"].max()
    assert well.sum() >= 3 and np.all((pk[well] > 0.2) & (pk[well] < 0.75))

    occupied = prof["count"] > 0
    speed = prof.loc[occupied, "speed_scaled"].to_numpy()
    assert np.all(np.isfinite(speed)) and np.all(speed > 0)
    scale = math.sqrt(2 * G * rec.inputs["geometry"]["drum_radius"])
    rim = d.omega * rec.inputs["geometry"]["drum_radius"] / scale
    # The dense bed is carried by the drum, slower than its rim; grains cascading over the pipe
    # may pass the rim speed but not the rim speed plus a free fall across the drum. (The ring
    # is one diameter wide at a wall, so its packing is lower than the bulk's; the flow starting
    # over the pipe's top reaches 0.30.)
    dense = (prof["packing"] > 0.35).to_numpy()
    assert dense.any() and np.all(prof["speed_scaled"].to_numpy()[dense] < rim)
    assert np.all(speed < rim + math.sqrt(2.0))

    regime = json.loads((out / "regime.json").read_text())
    assert regime["regime"] in ("MU", "BF", "MD") and regime["reason"]
    for key in ("F_over", "F_under", "under_share", "depleted_top_back_deg", "regime_per_rev", "rev_agreement"):
        assert key in regime["evidence"]
    assert regime["thresholds"]["s_low"] == pytest.approx(0.1)
    # the call says how sure it is: one revolution gives no spread, so it is marked uncertain
    assert set(regime["margins"]) == {"s_low", "s_high"} or set(regime["margins"]) == {"top_packing"}
    assert regime["uncertain"] is True and any("no revolution spread" in r for r in regime["uncertain_reasons"])
    assert regime["second"]["regime"] in ("MU", "BF", "MD") and isinstance(regime["agree"], bool)
    assert regime["evidence"]["top_packing"] >= 0 and "downhill_under_deg" in regime["evidence"]
    zones = json.loads((out / "zones.json").read_text())
    assert zones["zone1_peak"] == pytest.approx(result.zones.zone1_peak)
    opts = json.loads((out / "options.json").read_text())
    assert opts["drumlig"] and opts["resolved"]["voxel_size"] == pytest.approx(0.2 * d.radius_mean)
    assert opts["resolved"]["skip"] == 0.0 and opts["options"]["skip"] is None
    assert opts["frames_used"]["ring"][0]["timestep"] == 0
    assert len(opts["dumps"]["ring"]) >= opts["options"]["n_bins"]  # every dump file listed
    assert result.summary()["regime"] == regime["regime"]


def test_cache_force_and_option_change(real, count_compute):
    first = analyse_run(real)  # may come from the cache of the chain test: either way it is stored
    stamp = (real / "analysis" / "options.json").stat().st_mtime_ns
    n = len(count_compute)
    again = analyse_run(real)
    assert again.from_cache and len(count_compute) == n
    assert (real / "analysis" / "options.json").stat().st_mtime_ns == stamp
    pd.testing.assert_frame_equal(again.profile, first.profile, check_dtype=False)
    assert again.regime.regime == first.regime.regime
    assert again.regime.uncertain == first.regime.uncertain and again.regime.agree == first.regime.agree
    assert again.regime.second["regime"] == first.regime.second["regime"]
    assert again.summary()["uncertain"] == first.summary()["uncertain"]
    assert plain(again.zones.as_dict()) == plain(first.zones.as_dict())
    assert again.summary()["zone1_peak"] == pytest.approx(first.summary()["zone1_peak"])

    forced = analyse_run(real, force=True)
    assert not forced.from_cache and len(count_compute) == n + 1

    coarse = analyse_run(real, AnalysisOptions(voxel_size=0.0012))
    assert not coarse.from_cache and len(count_compute) == n + 2
    assert json.loads((real / "analysis" / "options.json").read_text())["resolved"]["voxel_size"] == 0.0012
    assert analyse_run(real, AnalysisOptions(voxel_size=0.0012)).from_cache

    # The ring packing's method is an option too: recorded, in the cache key, and within the
    # voxel error of the default (same step, a real run's overlaps: no fallback).
    square = analyse_run(real, AnalysisOptions(packing_method="chords"))
    assert not square.from_cache and len(count_compute) == n + 3
    assert json.loads((real / "analysis" / "options.json").read_text())["resolved"]["packing_method"] == "chords"
    polar = analyse_run(real)
    assert json.loads((real / "analysis" / "options.json").read_text())["resolved"]["packing_method"] == "polar"
    diff = np.abs(square.profile["packing"].to_numpy() - polar.profile["packing"].to_numpy())
    assert 0 < diff.max() < 0.01


def test_the_flowing_layer_is_read_off_the_section_map(real, count_compute, capsys):
    base = analyse_run(real)
    # the small scene's surface is too short to fit (2 columns): the layer columns say so
    assert json.loads((real / "analysis" / "repose.json").read_text())["angle"] is None
    assert base.layer is None and all(math.isnan(base.summary()[k]) for k in
                                      ("layer_depth", "layer_zero_depth", "layer_pipe_bottom_depth", "layer_reach"))
    # on a map with a known layer (tests/test_layer.py), the row is that layer's, at the run's speed
    rd, omega = 0.2, base.record["run"]["omega"]
    known = dataclasses.replace(
        base, section=section_map(1.0, 0.03, 0.07, omega=omega, rd=rd), repose={"slope": 1.0, "intercept": 0.03},
        record={**base.record, "run": {**base.record["run"], "drum_radius": rd, "pipe_radius": 0.02}})
    row = known.summary()
    assert row["layer_depth"] == pytest.approx(0.9 * 0.07, abs=1e-3)
    h = 0.03 / math.sqrt(2)
    assert row["layer_zero_depth"] == pytest.approx((omega * h + 0.5) / (omega + 0.5 / 0.07), abs=1e-3)
    assert row["layer_pipe_bottom_depth"] == pytest.approx(h + 0.02)
    assert row["layer_reach"] == pytest.approx(row["layer_pipe_bottom_depth"] / row["layer_zero_depth"])
    _echo_run(known)
    said = capsys.readouterr().out
    assert f"flowing layer {1e3 * row['layer_depth']:.0f} mm deep" in said and f"reach {row['layer_reach']:.2f}" in said
    _echo_run(base)
    assert "flowing layer" not in capsys.readouterr().out  # no surface fit, no line
    # the layer options key no cache (it is read off the stored map), but options.json says which were used
    n = len(count_compute)
    other = analyse_run(real, AnalysisOptions(layer=LayerOptions(base_fraction=0.5)))
    assert other.from_cache and len(count_compute) == n and "layer" not in other.record["resolved"]
    stored = json.loads((real / "analysis" / "options.json").read_text())
    assert stored["options"]["layer"]["base_fraction"] == 0.5 and stored["key"] == base.record["key"]
    assert dataclasses.replace(known, options=other.options).summary()["layer_depth"] == pytest.approx(0.5 * 0.07, abs=1e-3)
    again = analyse_run(real)
    assert again.from_cache and len(count_compute) == n
    assert json.loads((real / "analysis" / "options.json").read_text())["options"]["layer"] == LayerOptions().as_dict()


def test_a_crash_while_writing_keeps_the_previous_results(real, monkeypatch):
    analyse_run(real)
    before = (real / "analysis" / "options.json").read_text()

    def boom(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(analysis, "_write_vtk", boom)
    with pytest.raises(RuntimeError):
        analyse_run(real, AnalysisOptions(n_bins=10))
    assert (real / "analysis" / "options.json").read_text() == before
    assert not [p for p in real.iterdir() if p.name.startswith(".analysis")]


# ------------------------------------------------------------------------ synthetic runs


def test_rigid_rotation_gives_v_theta_omega_rho_per_revolution(synthetic):
    rec = RunRecord.load(synthetic)
    omega = rec.derived.omega
    result = analyse_run(synthetic)
    assert result.n_revolutions == 2  # the three frames of revolution 2 are incomplete
    assert result.record["revolutions_used"] == [0, 1]
    rho = ring_mean_rho(rec)
    occ = np.isfinite(rho)
    per = result.per_revolution
    for rev, spin in ((0, 1.0), (1, 2.0)):
        got = per[per["rev"] == rev].sort_values("bin")
        np.testing.assert_allclose(got["v_theta"].to_numpy()[occ], spin * omega * rho[occ], rtol=1e-9)
        assert got["n_frames"].iloc[0] == pytest.approx(rec.derived.steps_per_revolution / rec.derived.ring_dump_every, abs=1.01)
    prof = result.profile
    np.testing.assert_allclose(prof["v_theta"].to_numpy()[occ], 1.5 * omega * rho[occ], rtol=1e-9)
    scale = math.sqrt(2 * G * rec.inputs["geometry"]["drum_radius"])
    np.testing.assert_allclose(prof["speed_scaled"].to_numpy()[occ], 1.5 * omega * rho[occ] / scale, rtol=1e-9)
    assert np.all(np.isnan(prof["v_theta"].to_numpy()[~occ]))
    # the bed moves counter-clockwise everywhere: no flux under the pipe
    assert result.regime.regime == "MU" and result.regime.evidence["F_under"] == 0.0
    assert result.regime.evidence["regime_per_rev"] == ["MU", "MU"]
    # the section map of a rigid rotation: v = omega x r at the cell's particles
    sec = result.section.dropna(subset=["vx"])
    assert len(sec) > 10 and np.all(sec["vy"][sec["x"] > 0.02] > 0)


def test_skip_and_revolutions_choose_the_revolutions(synthetic):
    rec = RunRecord.load(synthetic)
    omega = rec.derived.omega
    rho = ring_mean_rho(rec)
    occ = np.isfinite(rho)
    second = analyse_run(synthetic, AnalysisOptions(skip=1))
    assert second.n_revolutions == 1 and second.record["t_start"] == pytest.approx(rec.derived.period)
    np.testing.assert_allclose(second.profile["v_theta"].to_numpy()[occ], 2 * omega * rho[occ], rtol=1e-9)
    # full frames of the section map come from the same window
    times = [f["time"] for f in second.record["frames_used"]["full"]]
    assert min(times) >= rec.derived.period * (1 - 1e-9) and max(times) < 2 * rec.derived.period
    first = analyse_run(synthetic, AnalysisOptions(revolutions=1))
    assert first.record["revolutions_used"] == [0]
    np.testing.assert_allclose(first.profile["v_theta"].to_numpy()[occ], omega * rho[occ], rtol=1e-9)
    with pytest.raises(AnalysisError, match="no complete revolution after a skip of"):
        analyse_run(synthetic, AnalysisOptions(skip=1.5))


# plots.plot_section_map hands matplotlib's quiver all-zero arrows here (its autoscale divides by 0)
@pytest.mark.filterwarnings("ignore:.*encountered in:RuntimeWarning")
def test_a_still_bed_is_analysed_without_a_regime_call(tmp_path, mesh_cache, count_compute):
    run = fake_run(tmp_path, mesh_cache, beta=2.0, revolutions=1.0, spin=lambda rev: 0.0)  # pipe buried
    # the coarse lattice leaves some ring bins thin: count none as depleted
    opts = AnalysisOptions(regime=RegimeOptions(zones=ZoneOptions(depletion_packing=0.0)))
    result = analyse_run(run, opts)
    assert result.regime is None and "no downhill flux" in result.regime_error
    assert result.zones.zone3_extent == 0.0 and result.zones.depletion_threshold == 0.0
    stored = json.loads((run / "analysis" / "regime.json").read_text())
    assert stored["regime"] is None and stored["reason"] == result.regime_error and stored["thresholds"]
    again = analyse_run(run, opts)
    assert again.from_cache and again.regime is None and again.regime_error == result.regime_error
    assert again.summary()["regime"] is None and len(count_compute) == 1


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"voxel_size": -1e-3}, "voxel_size"),
        ({"revolutions": 0}, "revolutions"),
        ({"skip": -1}, "skip"),
        ({"n_bins": 2.5}, "n_bins"),
        ({"section_solid": "exact"}, "section_solid"),
        ({"end_band": float("nan")}, "end_band"),
        ({"packing_method": "cubes"}, "packing_method must be one of polar, chords, voxels"),
    ],
)
def test_bad_options(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        AnalysisOptions(**kwargs)


def test_options_that_do_not_fit_the_run(synthetic):
    with pytest.raises(ConfigError, match="beyond the ring dumps"):
        analyse_run(synthetic, AnalysisOptions(ring_width=0.05))
    with pytest.raises(ConfigError, match="leaves no drum length"):
        analyse_run(synthetic, AnalysisOptions(end_band=0.02))
    opts = AnalysisOptions(voxel_size=0.4e-3, revolutions=1)
    assert opts.as_dict()["voxel_size"] == 0.4e-3 and "s_low" in opts.as_dict()["regime"]


def test_study_of_several_runs(tmp_path, mesh_cache):
    root = tmp_path / "study"
    fake_run(root, mesh_cache, beta=0.5, name="b050")
    fake_run(root, mesh_cache, beta=1.0, name="b100")
    fake_run(root, mesh_cache, beta=0.5, revolutions=0.5, name="short")
    failed = render_run(small_scene(), root, name="failed", mesh_cache=mesh_cache)  # no dumps needed
    (failed / "status.json").write_text(json.dumps({"state": "failed", "reason": "atoms lost"}))
    calls = []
    table = analyse_runs(root, jobs=2, progress=lambda done, total: calls.append((done, total)))
    assert calls[-1] == (4, 4)
    status = dict(zip(table["run"], table["status"]))
    assert status == {"b050": "analysed", "b100": "analysed", "failed": "skipped", "short": "skipped"}
    reasons = dict(zip(table["run"], table["reason"]))
    assert "atoms lost" in reasons["failed"] and "complete revolution" in reasons["short"]
    on_disk = pd.read_csv(root / "summary.csv")
    assert list(on_disk.columns[:13]) == ["run", "froude", "rpm", "beta", "ratio", "config", "fidelity", "regime",
                                         "zone1_peak", "zone1_angle", "zone2_peak", "zone2_angle", "zone3_extent"]
    # every row, skipped ones too, says the fidelity its run was rendered at: the small scene is standard
    assert set(on_disk["fidelity"]) == {"standard"}
    assert set(on_disk.loc[on_disk["status"] == "analysed", "regime"]) == {"MU"}
    assert (on_disk.loc[on_disk["status"] == "analysed", "n_revolutions"] == 2).all()
    figs = sorted(p.name for p in (root / "figures").iterdir())
    assert figs == ["profiles_vs_b_R3.33.png", "section_maps_fr0.134.png", "zone_peaks_vs_b_R3.33.png"]
    assert (root / "bed_behaviour.png").is_file()
    assert len(table.attrs["figures"]) == 4

    # the second pass is read from every run's cache, in this process
    again = analyse_runs(root, jobs=1)
    assert set(again.loc[again["run"].isin(["b050", "b100"]), "status"]) == {"cached"}


def test_a_single_analysable_run_makes_no_comparison_figures(tmp_path, mesh_cache):
    root = tmp_path / "one"
    fake_run(root, mesh_cache, name="only", revolutions=1.0)
    table = analyse_runs(root, jobs=1)
    assert list(table["status"]) == ["analysed"]
    assert not (root / "bed_behaviour.png").exists() and not any((root / "figures").iterdir())


# ------------------------------------------------------------------------ command line


def run_cli(capsys, *args) -> tuple[int, str, str]:
    try:
        main(["analyse", *args])
        code = 0
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_packing_methods_are_the_rings():
    from drumlig.cli import analyse
    from drumlig.analyse.fields.packing import PACKING_METHODS
    from drumlig.analyse.fields.ring_field import RING_PACKING_METHOD

    opt = next(p for p in analyse.params if p.name == "packing_method")
    assert tuple(opt.type.choices) == PACKING_METHODS and opt.default == RING_PACKING_METHOD


def test_cli_on_a_run_and_on_a_folder(capsys, synthetic):
    code, out, err = run_cli(capsys, str(synthetic), "--quiet", "--voxel", "0.8mm")
    assert code == 0, err
    assert "MU: under share" in out and "zone I peak" in out and "voxel 0.8 mm" in out
    code, out, err = run_cli(capsys, str(synthetic.parent), "--quiet", "--jobs", "1")
    assert code == 0, err
    assert synthetic.name in out and "summary:" in out


@pytest.mark.parametrize(
    "args,match",
    [
        (["{tmp}"], "holds no run folder"),
        (["{tmp}/missing"], "neither a run folder"),
        (["{run}", "--voxel", "0.4"], "expected a positive length with a unit"),
        (["{run}", "--voxel", "fast"], "expected a positive length with a unit"),
        (["{run}", "--voxel", "0mm"], "must be > 0"),
        (["{run}", "--revolutions", "0"], "revolutions"),
        (["{run}", "--packing-method", "cubes"], "'cubes' is not one of 'polar', 'chords', 'voxels'"),
    ],
)
def test_cli_errors_are_one_line(capsys, tmp_path, synthetic, args, match):
    argv = [a.format(tmp=tmp_path, run=synthetic) for a in args]
    code, out, err = run_cli(capsys, *argv)
    assert code == (2 if "--packing-method" in argv or "--revolutions" in argv else 1)
    assert match in err and err.startswith("drumlig: error:")
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_parse_length():
    assert parse_length("0.4mm") == pytest.approx(4e-4)
    assert parse_length(" 8e-4 m ") == pytest.approx(8e-4)
    assert parse_length("1.2MM".lower()) == pytest.approx(1.2e-3)
    with pytest.raises(ConfigError):
        parse_length("0.4 cm")


def test_end_band_bench_reads_a_linked_copy(tmp_path, mesh_cache):
    """bench/end_band.py: the band's ring length, the same call as drumlig's own analysis at band
    0, and the run's own folder left without an analysis of its own."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("end_band", Path(__file__).resolve().parents[1] / "bench" / "end_band.py")
    end_band = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(end_band)
    run = fake_run(tmp_path, mesh_cache)
    length = float(RunRecord.load(run).inputs["geometry"]["drum_length"])
    rows = [end_band.band_row(run, b) for b in (0.0, 0.1 * length)]
    assert not (run / "analysis").exists()
    assert [r["ring_length_m"] for r in rows] == pytest.approx([length, 0.8 * length])
    own = analyse_run(run)
    assert rows[0]["s"] == pytest.approx(own.regime.evidence["under_share"])
    assert rows[0]["call"] == own.regime.regime
    assert all(math.isfinite(r["s"]) for r in rows)


def test_the_surface_shape_is_read_off_the_repose_fit(real, capsys):
    base = analyse_run(real)
    # no surface fit on the small scene: NaN columns and no line
    assert base.surface is None and all(math.isnan(base.summary()[k]) for k in
                                        ("surface_bow", "surface_s", "surface_residual"))
    _echo_run(base)
    assert "free surface" not in capsys.readouterr().out
    x = np.linspace(-0.12, 0.12, 25)
    u = x / 0.12
    y = 0.6 * x + 0.01 - 0.004 * (5 * u**3 - 3 * u) / 2 + 0.002 * (3 * u**2 - 1) / 2  # S -4 mm (P3), bow 2 mm (P2)
    known = dataclasses.replace(base, repose={"angle": 31.0, "x": list(x), "y_surface": list(y)})
    row = known.summary()
    assert row["surface_s"] == pytest.approx(-0.004) and row["surface_bow"] == pytest.approx(0.002)
    assert row["surface_residual"] == pytest.approx(known.surface.residual) and row["surface_residual"] > 0.001
    _echo_run(known)
    assert "free surface: S -4.0 mm, bow +2.0 mm" in capsys.readouterr().out


def test_the_outline_is_read_off_the_stored_map_and_keys_no_cache(real, capsys, count_compute):
    from drumlig.analyse.fields.section import fit_free_surface, solid_fraction_grid

    base = analyse_run(real)
    assert base.outline is None and math.isnan(base.summary()["outline_angle"])  # no repose fit, no outline
    # a map whose material tops out on y = 0.6 x + 0.02, under a dilute stream on the downhill side
    rd, rp, cell = 0.2, 0.04, 0.008
    c = np.arange(-rd + cell / 2, rd, cell)
    X, Y = np.meshgrid(c, c, indexing="ij")
    top = 0.6 * X + 0.02
    sf = np.where(Y < top, np.where((X < -0.06) & (Y >= top - 0.05), 0.12, 0.6), 0.0)
    sf = np.where((np.hypot(X, Y) < rp) | (np.hypot(X, Y) > rd), 0.0, sf)
    section = pd.DataFrame({"x": X.ravel(), "y": Y.ravel(), "solid_fraction": sf.ravel()})
    repose = fit_free_surface(*solid_fraction_grid(section), rd, rp).as_dict()
    run = {**base.record["run"], "drum_radius": rd, "pipe_radius": rp}
    known = dataclasses.replace(base, section=section, repose=repose, record={**base.record, "run": run})
    row = known.summary()
    assert row["outline_angle"] == pytest.approx(math.degrees(math.atan(0.6)), abs=1.0)  # a cell's interpolation
    assert row["angle_of_repose"] > row["outline_angle"] + 3 and row["outline_step"] < 2 * cell < row["surface_step"]
    assert row["outline_gap"] == pytest.approx(0.05, abs=cell)  # the stream's depth over the bed
    _echo_run(known)
    assert f"outline of the flow (at 0.1 of the bulk): {row['outline_angle']:.1f} deg" in capsys.readouterr().out
    labels = list(analysis._surfaces(known))  # what the section map draws
    assert labels == [f"surface, half the bulk: {row['angle_of_repose']:.1f} deg",
                      f"outline, 0.1 of the bulk: {row['outline_angle']:.1f} deg"]
    # another threshold: a cache hit, the summary follows it, options.json records it, the map is redrawn
    n = len(count_compute)
    figure, record = real / "analysis" / "section_map.png", real / "analysis" / "options.json"
    drawn = figure.stat().st_mtime_ns
    other = analyse_run(real, AnalysisOptions(outline_threshold=0.3))
    assert other.from_cache and len(count_compute) == n and "outline_threshold" not in other.record["resolved"]
    assert json.loads(record.read_text())["options"]["outline_threshold"] == 0.3
    assert figure.stat().st_mtime_ns > drawn
    written, drawn = record.stat().st_mtime_ns, figure.stat().st_mtime_ns
    assert analyse_run(real, AnalysisOptions(outline_threshold=0.3)).from_cache  # the same again: nothing rewritten
    assert record.stat().st_mtime_ns == written and figure.stat().st_mtime_ns == drawn
    at_bed = dataclasses.replace(known, options=other.options).summary()
    assert at_bed["outline_angle"] > row["outline_angle"] + 3  # 0.3 of the bulk is under the 0.2 stream
    for bad in (0, 1.0, True, "0.1"):
        with pytest.raises(ConfigError, match="outline_threshold must lie strictly between 0 and 1"):
            AnalysisOptions(outline_threshold=bad)


def test_the_central_zone_is_read_off_the_stored_map_and_keys_no_cache(real, capsys, count_compute):
    from drumlig.analyse.regions import bed_regions

    base = analyse_run(real)
    # a lower half-bed turning with the drum: all plug; slow within f Rd of the axis
    rd, omega, cell = 0.2, 2.0, 0.008
    c = np.arange(-rd + cell / 2, rd, cell)
    X, Y = (a.ravel() for a in np.meshgrid(c, c, indexing="ij"))
    bed = (Y < 0) & (np.hypot(X, Y) < rd)
    vx, vy = np.where(bed, -omega * Y, np.nan), np.where(bed, omega * X, np.nan)
    section = pd.DataFrame({"x": X, "y": Y, "vx": vx, "vy": vy, "speed": np.hypot(vx, vy),
                            "solid_fraction": np.where(bed, 0.6, 0.0)})
    run = {**base.record["run"], "drum_radius": rd, "omega": omega}
    resolved = {**base.record["resolved"], "section_cell": cell}
    known = dataclasses.replace(base, section=section, repose={"bulk": 0.6},
                                record={**base.record, "run": run, "resolved": resolved})
    row = known.summary()
    expect = bed_regions(section, 0.6, omega, rd)
    assert row["material_area"] == pytest.approx(np.count_nonzero(bed) * cell**2)
    assert row["central_plug_area"] == pytest.approx(row["material_area"])
    assert row["central_slow_area"] == pytest.approx(expect.slow_area) and 0 < expect.slow_area < row["material_area"]
    assert row["central_slow_radius"] < 0.25 * rd < row["central_plug_radius"]  # the eye at the axis, the plug all
    _echo_run(known)
    assert (f"central zone (mean velocity below 0.25 omega Rd): {1e4 * expect.slow_area:.0f} cm^2 of "
            f"{1e4 * row['material_area']:.0f} cm^2 of material; the plug turning with the drum "
            f"{1e4 * row['material_area']:.0f} cm^2") in capsys.readouterr().out
    wider = dataclasses.replace(known, options=AnalysisOptions(central_speed_fraction=0.5)).summary()
    assert wider["central_slow_area"] > row["central_slow_area"]
    assert math.isnan(dataclasses.replace(known, repose={}).summary()["central_plug_area"])  # no bulk, no zones
    # another limit: a cache hit that options.json records
    n, record = len(count_compute), real / "analysis" / "options.json"
    other = analyse_run(real, AnalysisOptions(central_speed_fraction=0.4))
    assert other.from_cache and len(count_compute) == n and "central_speed_fraction" not in other.record["resolved"]
    assert json.loads(record.read_text())["options"]["central_speed_fraction"] == 0.4
    for bad in (0, 1.0, True, "0.25"):
        with pytest.raises(ConfigError, match="central_speed_fraction must lie strictly between 0 and 1"):
            AnalysisOptions(central_speed_fraction=bad)
