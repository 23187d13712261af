"""Heat conduction (issue 16, part 2): the [heat] section, its decks, and checks in the real engine.

The engine checks (docs/heat.md, "Checks"): (1) two spheres in static contact against the law
read from the engine's source, with the area correction on and off; (2) the energy balance of
a bed heated by the pipe; (3) a still bed against the hot pipe: temperature falling with the
distance from the pipe, the heat rate decaying in time; (4) a resume carrying the bead
temperatures on; (5) the hook for part 1's penetration estimate.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from conftest import needs_engine, run_engine
from drumlig import dump
from drumlig.errors import ConfigError
from drumlig.render.folder import deck_identity, deck_texts, render_run
from drumlig.render.heat import HEAT_COLUMNS, Heat, overlap_ratio
from drumlig.render.record import RunRecord
from drumlig.render.scene import Geometry, Motion, Output, Scene, small_scene

# ---------------------------------------------------------------------------------------
# Scene and decks (no engine)
# ---------------------------------------------------------------------------------------


def test_a_scene_without_heat_keeps_its_id_and_its_deck_id():
    # The ids of drumlig before [heat] existed (measured on the commit before it); the small
    # scene has changed since (24 facets around a circle, overfill 1), so its old self is pinned.
    # Both were height-trimmed, as every bed was before drumlig 0.4.
    height = {"trim": "height"}
    assert Scene().updated(fill=height).id == "139b1a23130a"
    old_small = small_scene().updated(fill={"overfill": 2.0, **height}, numerics={"mesh_size": 0.008, "min_segments": 48})
    assert old_small.id == "6eee801d3d84"
    # the deck of drumlig 0.4 (count trim; its version is part of the deck id): heat changed nothing in it
    assert deck_identity(Scene()).id == "40493789a4ef"
    assert "heat" not in Scene().to_dict()
    fresh, resume = deck_texts(small_scene())
    assert "heat" not in fresh.lower() and "Temp" not in fresh and "heat" not in resume.lower()


def test_heat_round_trips_through_toml_and_changes_the_id(tmp_path):
    import tomli_w

    s = small_scene(heat=Heat(pipe_temperature=373.15, adiabatic=("drum",)))
    path = tmp_path / "scene.toml"
    path.write_text(tomli_w.dumps(s.to_dict()))
    back = Scene.from_toml(path)
    assert back == s and back.id == s.id != small_scene().id
    assert Scene.from_dict({"heat": {}}).heat == Heat()


@pytest.mark.parametrize("heat, match", [
    ({"pipe_temperature": 0}, "heat.pipe_temperature=0.0 must be a number in (0, 100000] K"),
    ({"bead_conductivity": -1.0}, "bead_conductivity"),
    ({"adiabatic": ["pipe"]}, "the pipe is never adiabatic"),
    ({"contact_area": "projection"}, "needs contact_area='overlap'"),
    ({"contact_area": "constant", "area_correction": False}, "contact_area='constant' is unknown"),
    ({"colour": 1}, "unknown key 'colour'"),
])
def test_bad_heat_values_are_one_line_errors(heat, match):
    with pytest.raises(ConfigError, match=re.escape(match)):
        Scene.from_dict({"heat": heat}).validate()


def test_heat_deck_holds_the_pipe_temperature_and_leaves_the_drum_adiabatic():
    s = small_scene(heat=Heat())
    fresh, resume = deck_texts(s)
    for deck in (fresh, resume):
        assert "fix pipe all mesh/surface file meshes/pipe.stl type 2 temperature 353.15\n" in deck
        assert "fix drum all mesh/surface file meshes/drum.stl type 2\n" in deck
        assert "heat/gran/conduction initial_temperature 293.15 contact_area overlap area_correction yes" in deck
        assert "youngsModulusOriginal peratomtype 6.3e+10 1.93e+11" in deck
        assert "file dumps/heat_${heat_start}.dat" in deck
        assert " ".join(HEAT_COLUMNS) in deck
    assert "set group all property/atom Temp 293.15" in fresh and "property/atom Temp" not in resume
    # a held drum gets the wall temperature
    assert "dump wall_heat all local" in fresh and "# 0 drum, 1 pipe, 2 plate0, 3 plate1)" in fresh
    held, _ = deck_texts(small_scene(heat=Heat(adiabatic=("plates",), wall_temperature=300.0)))
    assert "meshes/drum.stl type 2 temperature 300\n" in held and "plate0.stl type 2\n" in held
    # the wall heat dumps' first column indexes the meshes of fix walls, in this order
    from drumlig.render.folder import scene_meshes
    from drumlig.render.heat import wall_mesh_ids

    for scene in (s, Scene(), small_scene(geometry=Geometry(drum_radius=0.05, drum_length=0.024, ends="periodic"))):
        assert tuple(scene_meshes(scene).all()) == wall_mesh_ids(scene)


def test_the_engine_correction_factors():
    # bead-bead: same Poisson ratio, so Y*/Y*_real = E/E_real; Hooke's exponent is 1
    assert overlap_ratio((1e6, 0.3, 1e6, 0.3), (63e9, 0.3, 63e9, 0.3)) == pytest.approx(1e6 / 63e9)
    # Hertz (exponent 1.5) would scale the overlap by the 2/3 power
    assert overlap_ratio((1e6, 0.3, 1e6, 0.3), (63e9, 0.3, 63e9, 0.3), 1.5) == pytest.approx((1e6 / 63e9) ** (2 / 3))


# ---------------------------------------------------------------------------------------
# (1) Two spheres in static contact
# ---------------------------------------------------------------------------------------

PAIR_DECK = """units si
atom_style granular
atom_modify map array
boundary f f f
newton off
communicate single vel yes
region domain block -0.05 0.05 -0.05 0.05 -0.05 0.05 units box
create_box 2 domain
neighbor 0.002 bin
neigh_modify delay 0
fix m_kn all property/global kn peratomtypepair 2 4000 727 727 727
fix m_kt all property/global kt peratomtypepair 2 1200 263 263 263
fix m_gn all property/global gamman peratomtypepair 2 141 49 49 49
fix m_gt all property/global gammat peratomtypepair 2 0 0 0 0
fix m_mu all property/global coefficientFriction peratomtypepair 2 0.7 0.75 0.75 0.75
fix m_Y all property/global youngsModulus peratomtype {E} 1e5
fix m_nu all property/global poissonsRatio peratomtype {nu} 0.37
fix m_Yo all property/global youngsModulusOriginal peratomtype {E_real} 193e9
fix m_k all property/global thermalConductivity peratomtype {k} 16.2
fix m_c all property/global thermalCapacity peratomtype {c} 477
pair_style gran model hooke/stiffness tangential history tangential_damping off
pair_coeff * *
timestep 1e-5
fix heat all heat/gran/conduction initial_temperature {T2} area_correction {correction} store_contact_data yes
create_atoms 1 single {x1} 0. 0. units box
create_atoms 1 single {x2} 0. 0. units box
set group all diameter {d} density 2500
run 0
set atom 1 property/atom Temp {T1}
variable q1 equal f_heatFlux[1]
variable q2 equal f_heatFlux[2]
variable A1 equal f_contactAreaConduction[1]
thermo_style custom step v_q1 v_q2 v_A1 f_heat
thermo_modify format float %.15g
thermo 1
run 2
"""


def _pair_run(tmp_path: Path, correction: str, R: float = 0.004, gap: float = 2e-4, k: float = 1.4,
              E: float = 1e6, E_real: float = 63e9) -> dict[str, float]:
    """Two beads of radius R overlapping by ``gap``, at rest, 100 K apart: the first step's heat rates."""
    run = tmp_path / f"pair_{correction}"
    run.mkdir()
    x = R - gap / 2
    (run / "pair.lmp").write_text(PAIR_DECK.format(E=E, nu=0.3, E_real=E_real, k=k, c=750, T1=400.0, T2=300.0,
                                                   correction=correction, x1=-x, x2=x, d=2 * R))
    proc = run_engine(run, "pair.lmp", timeout=60)
    assert proc.returncode == 0, (run / "log.screen").read_text()[-2000:]
    rows = _thermo_rows(run / "log.screen", "q1")
    step1 = rows[1]
    return {"q1": step1[1], "q2": step1[2], "area": step1[3], "energy": [r[4] for r in rows]}


def _thermo_rows(path: Path, first: str) -> list[list[float]]:
    lines = path.read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if first in line.split())
    rows = []
    for line in lines[start + 1:]:
        parts = line.split()
        if not parts or not re.match(r"^-?\d", parts[0]):
            break
        rows.append([float(p) for p in parts])
    return rows


@needs_engine
def test_two_spheres_follow_the_engine_law_and_the_area_correction(tmp_path):
    R, gap, k, dT = 0.004, 2e-4, 1.4, 100.0
    off = _pair_run(tmp_path, "no")
    on = _pair_run(tmp_path, "yes")
    for result, scale in ((off, 1.0), (on, 1e6 / 63e9)):
        delta = gap * scale
        # lens of two equal spheres at distance 2R - delta: a^2 = R delta - delta^2 / 4
        area = math.pi * (R * delta - delta**2 / 4)
        assert result["area"] == pytest.approx(area, rel=1e-9)
        # q = 4 k k / (k + k) sqrt(A) dT = 2 k sqrt(A) dT, into the colder sphere
        assert result["q2"] == pytest.approx(2 * k * math.sqrt(area) * dT, rel=1e-9)
        assert result["q1"] == pytest.approx(-result["q2"], rel=1e-12)
        # heat is only moved, never made: sum m c T stays constant to round-off
        assert max(result["energy"]) - min(result["energy"]) < 1e-9 * result["energy"][0]
    factor = off["q2"] / on["q2"]
    # uncorrected conduction overestimates by sqrt(E_real / E) for small overlaps (Hooke: delta ~ 1/E)
    assert factor == pytest.approx(math.sqrt(63e9 / 1e6), rel=0.01)
    assert 245 < factor < 255


# ---------------------------------------------------------------------------------------
# (2), (3): a still bed against the hot pipe
# ---------------------------------------------------------------------------------------

#: A heat capacity 750 000 times below glass's, so the still bed's conduction front moves a few
#: layers within a second of simulated time (the checks are of the engine, not of glass).
FAST_HEAT = Heat(bead_heat_capacity=1e-3, pipe_temperature=393.15)


@pytest.fixture(scope="module")
def still_bed(tmp_path_factory, mesh_cache) -> Path:
    """The small scene with heat, turning so slowly (Fr 1e-4, 0.02 revolution: 0.9 s) that it stays still."""
    # restarts 100 a revolution: one at step 5550, half way, for the resume check
    output = Output(full_dumps_per_revolution=200, ring_dumps_per_revolution=400, thermo_per_revolution=5000,
                    restarts_per_revolution=100)
    # The walls of a real run (48 facets around a circle): on the small scene's 24 the still
    # bed's heat rate at a dump differed by up to 7 % from the log rows 111 steps either side
    # (contacts on the coarser pipe settle in steps), more than the per-frame check allows.
    numerics = {"revolutions": 0.02, "mesh_size": 0.008, "min_segments": 48}
    scene = small_scene(output=output, motion=Motion(froude=1e-4), heat=FAST_HEAT).updated(numerics=numerics)
    run = render_run(scene, tmp_path_factory.mktemp("heat"), mesh_cache=mesh_cache)
    proc = run_engine(run, timeout=300)
    assert proc.returncode == 0, (run / "log.screen").read_text()[-2000:]
    return run


@needs_engine
def test_energy_balance_heat_from_the_pipe_is_the_heat_the_beads_store(still_bed):
    from drumlig.analyse.heat import energy_balance, read_heat_log

    log = read_heat_log(still_bed)
    balance = energy_balance(log)
    assert balance["stored"] > 0
    # the log samples the heat rate every few steps: the trapezoid misses what happens between
    # samples, at most the stated 2 %
    assert balance["relative_error"] < 0.02, balance
    # the per-bead pipe rates (one facet contact a bead) are a lower bound of the net rate
    assert (log["pipe_heat"] <= log["net_heat"] * 1.0001 + 1e-15).all()


@needs_engine
def test_still_bed_cools_with_distance_from_the_pipe_and_its_heat_rate_decays(still_bed):
    from drumlig.analyse.heat import read_heat_log

    record = RunRecord.load(still_bed)
    assert record.output["dump_columns"][-3:] == list(HEAT_COLUMNS)
    files = sorted((still_bed / "dumps").glob("full_*.bin"), key=lambda p: int(p.stem.split("_")[1]))
    last = list(dump.read_frames(files[-1:], columns=record.output["dump_columns"]))[-1].columns
    rho = np.hypot(last["x"], last["y"])
    rp, d = record.derived.pipe_radius, 2 * record.scene.particles.radius
    T0, Tp = FAST_HEAT.bed_temperature, FAST_HEAT.pipe_temperature
    assert ((last["f_Temp"] >= T0 - 1e-9) & (last["f_Temp"] <= Tp + 1e-9)).all()  # no over- or undershoot
    shells = [last["f_Temp"][(rho >= rp + i * d) & (rho < rp + (i + 1) * d)].mean() for i in range(3)]
    assert shells[0] > shells[1] > shells[2] > T0, shells
    log = read_heat_log(still_bed)
    n = len(log) // 10
    early, late = log["net_heat"].iloc[1:n + 1].mean(), log["net_heat"].iloc[-n:].mean()
    assert 0 < late < early, (early, late)


# ---------------------------------------------------------------------------------------
# (5) the hook for part 1
# ---------------------------------------------------------------------------------------


def test_penetration_hook_compares_an_estimate_with_the_engine_flux():
    import pandas as pd

    from drumlig.analyse.heat import compare_penetration

    ring = pd.DataFrame({"bin": [0, 1, 2], "theta_centre": [9.0, 27.0, 45.0], "flux": [100.0, 50.0, 0.0]})
    table = compare_penetration(ring, lambda theta: np.full_like(theta, 50.0))
    assert list(table["ratio"]) == [2.0, 1.0, 0.0]


def test_ring_heat_counts_revolutions_from_the_end_of_a_fractional_skip():
    from drumlig.analyse.heat import ring_heat

    # two revolutions after a skip of half a revolution, 10 frames each, one bead on the pipe in
    # bin 0 whose heat rate is 1 W in the first analysed revolution and 3 W in the second
    period, n = 1.0, 10
    times = 0.5 + np.arange(2 * n) / n
    frames = [(t, {"x": np.array([0.019]), "y": np.array([0.001]), "z": np.array([0.01]),
                   "f_Temp": np.array([300.0]), "pipe_heat": np.array([1.0 if t < 1.5 else 3.0])}) for t in times]
    profile, per_rev = ring_heat(frames, 0.015, 0.008, 0.02, period, t_start=0.5)
    area = 0.015 * math.radians(18.0) * 0.02
    assert sorted(per_rev["revolution"].unique()) == [0, 1]
    assert profile.loc[0, "revolutions"] == 2
    assert profile.loc[0, "flux"] == pytest.approx(2.0 / area)  # (1 + 3) / 2, not cut at whole periods
    assert profile.loc[0, "flux_std"] == pytest.approx(np.std([1.0, 3.0], ddof=1) / area)


def test_hertz_target_makes_the_corrected_radius_the_hertz_radius():
    import math

    from drumlig.render.heat import effective_modulus, hertz_radius, hertz_target_moduli

    model, real = (1e6, 0.3, 1e5, 0.37), (63e9, 0.3, 193e9, 0.37)
    R, F, kpp, kpw = 0.004, 6.575e-3, 4000.0, 727.27
    eb, ew = hertz_target_moduli(model, real, R, F, kpp, kpw)
    pair = overlap_ratio((model[0], model[1], model[0], model[1]), (eb, model[1], eb, model[1]))
    wall = overlap_ratio(model, (eb, model[1], ew, model[3]))
    # corrected areas ~ R delta' (pair) and 2 R delta' (wall) against the Hertz radii of the real materials
    assert math.sqrt(R * F / kpp * pair) == pytest.approx(hertz_radius(F, R / 2, effective_modulus(63e9, 0.3, 63e9, 0.3)))
    assert math.sqrt(2 * R * F / kpw * wall) == pytest.approx(hertz_radius(F, R, effective_modulus(*real)))
    fresh, _ = deck_texts(small_scene(heat=Heat(area_target="hertz")))
    assert "Hertz radius of the real materials at 1 bead weight" in fresh


@needs_engine
def test_heat_results_of_the_still_bed(still_bed, tmp_path):
    from drumlig.analyse.heat import analyse_heat, write_heat

    record = RunRecord.load(still_bed)
    files = sorted((still_bed / "dumps").glob("ring_*.bin"), key=lambda p: int(p.stem.split("_")[1]))
    dt = float(record.derived.dt)
    frames = ((f.timestep * dt, f) for f in dump.read_frames(files, columns=record.output["dump_columns"]))
    result = analyse_heat(record, frames)
    assert result.summary["ring_frames"]["exact"] == len(files) and result.summary["ring_frames"]["lower_bound"] == 0
    s = result.summary
    assert s["heat_rate"] > 0 and s["nusselt"] > 0 and 0 < s["pipe_contact_share"] <= 1
    assert s["energy_balance"]["relative_error"] < 0.02
    ring = result.ring
    assert len(ring) == 20 and (ring["flux"] >= 0).all() and ring["flux"].sum() > 0
    # per frame, the exact pipe heat of the ring's beads is the net heat rate at that step
    # (interpolated in the log: the still bed's rate varies smoothly; step 0 is the setup, left out)
    from drumlig.analyse.heat import pipe_heat_per_bead, read_wall_heat

    pipe = record.output["wall_meshes"].index("pipe")
    for frame in dump.read_frames(files[1:], columns=record.output["dump_columns"]):
        rows = read_wall_heat(still_bed / "dumps" / f"wallheat_{frame.timestep}.dump")
        exact = pipe_heat_per_bead(rows, frame.columns["id"], pipe).sum()
        net = np.interp(frame.timestep, result.log["step"], result.log["net_heat"])
        assert exact == pytest.approx(net, rel=0.05)
        # the engine leaves stale values in the heat column of contacts that carry no heat (the
        # adiabatic meshes): only the pipe's rows count
        assert exact <= rows[:, 3].sum() + 1e-12
    paths = write_heat(tmp_path, result)
    assert all(p.is_file() for p in paths.values()) and {"table", "ring", "summary", "figure"} <= set(paths)


@needs_engine
def test_a_resume_carries_the_bead_temperatures_on(still_bed, tmp_path):
    import shutil

    from drumlig.analyse.heat import read_heat_log

    restarts = sorted((still_bed / "restart").glob("drumlig.*.restart"), key=lambda p: int(p.name.split(".")[1]))
    middle = next(p for p in restarts if 0 < int(p.name.split(".")[1]) < 11000)
    step = int(middle.name.split(".")[1])
    copy = tmp_path / "resumed"
    shutil.copytree(still_bed, copy)
    for f in (copy / "dumps").glob("heat_*.dat"):
        f.unlink()
    proc = run_engine(copy, "resume.lmp", "-var", "restart_file", f"restart/{middle.name}", timeout=300)
    assert proc.returncode == 0, (copy / "log.screen").read_text()[-2000:]
    fresh = read_heat_log(still_bed).set_index("step")
    resumed = read_heat_log(copy).set_index("step")
    common = resumed.index.intersection(fresh.index)
    assert step <= common[0] < step + 2 * (fresh.index[1] - fresh.index[0])
    # the restart holds every bead's temperature: the stored heat picks up where the fresh run was
    # (half way it is already ~half the final gain, so a restart without temperatures would fail)
    assert resumed["heat_gain"].loc[common[0]] == pytest.approx(fresh["heat_gain"].loc[common[0]], rel=1e-3)
    assert resumed["heat_gain"].iloc[-1] == pytest.approx(fresh["heat_gain"].iloc[-1], rel=0.02)
