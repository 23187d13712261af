"""Rendered decks run in the real engine: the small scene, binary collisions, settled beds."""

from __future__ import annotations

import concurrent.futures as cf

import numpy as np
import pytest

from conftest import run_engine, settle_only
from drumlig.run.bed import surface_height
from drumlig.dump import read_frames
from drumlig.render.scene import Scene
from drumlig.run.thermo import PourMark
from drumlig.run.verify import run_collision
from drumlig.render.record import RunRecord

pytestmark = pytest.mark.engine


def frames(run, pattern):
    record = RunRecord.load(run)
    return list(read_frames(sorted(run.glob(pattern)), columns=record.output["dump_columns"]))


def test_small_scene_runs_without_loss_and_the_drum_turns(small_run):
    log = (small_run / "log.screen").read_text()
    assert "ERROR" not in log
    record = RunRecord.load(small_run)
    full = frames(small_run, "dumps/full_*.bin")
    settled = frames(small_run, "dumps/settled_*.bin")[0]
    assert full[-1].timestep >= record.derived.steps_total - record.derived.full_dump_every
    # No atom lost between the settled bed and the end of rotation.
    assert {f.natoms for f in full} == {settled.natoms}
    # Counter-clockwise about +z: beads at the wall move with it, v_theta > 0, near its speed.
    last = full[-1]
    x, y, vx, vy = last["x"], last["y"], last["vx"], last["vy"]
    rho = np.hypot(x, y)
    wall = rho > record.inputs["geometry"]["drum_radius"] - 2 * record.derived.diameter_mean
    v_theta = (x * vy - y * vx) / rho
    rim = record.derived.omega * record.inputs["geometry"]["drum_radius"]
    assert 0.5 * rim < v_theta[wall].mean() < 1.05 * rim
    # The ring dumps hold only the particles near the pipe.
    ring = frames(small_run, "dumps/ring_*.bin")[-1]
    rho_ring = np.hypot(ring["x"], ring["y"])
    assert rho_ring.max() <= record.derived.ring_dump_outer + 1e-9
    assert ring.natoms < last.natoms


@pytest.mark.parametrize("kind", ["pair", "wall"])
def test_collision_matches_the_spring_dashpot_formulas(kind):
    s = Scene()
    d = s.derive()
    contact = d.particle_particle if kind == "pair" else d.particle_wall
    result = run_collision(kind, contact, s.particles.radius, s.particles.material.density)
    assert result.restitution_error < 0.005, result
    assert result.contact_time_error < 0.01, result


def test_settled_bed_surface_is_within_one_diameter_of_h0(tmp_path, mesh_cache):
    """The height trim (fill.trim = "height") puts the still surface on h0.

    At beta -0.5 the pipe pokes out of the target bed: beads resting on it stand above the
    pour's target long before the bed does, and the pour must keep going (it once stopped
    there: a 0.1 m C0 drum settled at -0.0145 m for h0 = +0.015 m). The top is measured
    beside the pipe."""
    betas = (-0.5, 0.5, 1.5)
    # One of them also dumps the wall meshes (VTK for ParaView).
    runs = [settle_only(beta, tmp_path, mesh_cache, mesh_dumps=beta > 1) for beta in betas]
    low = RunRecord.load(runs[0]).derived
    assert low.pipe_radius + 0.9 * low.radius_mean > low.pour_top_target  # the case above
    with cf.ThreadPoolExecutor(2) as pool:
        results = list(pool.map(run_engine, runs))
    for beta, run, proc in zip(betas, runs, results):
        assert proc.returncode == 0, (run / "log.screen").read_text()[-2000:]
        record = RunRecord.load(run)
        geometry = record.inputs["geometry"]
        bed = frames(run, "dumps/settled_*.bin")[0]
        surface = surface_height(bed["y"], bed["radius"], geometry["drum_radius"],
                                 record.derived.pipe_radius, geometry["drum_length"])
        h0 = record.derived.h0
        assert abs(surface - h0) < record.derived.diameter_mean, (beta, surface, h0)
        if beta > 1:  # the space above the bed ran out before the target: the pour said so and stopped
            marks = [m for m in map(PourMark.parse, (run / "log.screen").read_text().splitlines()) if m]
            assert marks[-1].top < marks[-1].target and marks[-1].pour < marks[-1].max_pours, marks[-1]
            assert f"pour {marks[-1].pour} found no room for a bead" in (run / "log.screen").read_text()
        walls = sorted(run.glob("dumps/walls_*.vtk"))
        assert bool(walls) == (beta > 1)
        if walls:
            assert walls[0].read_text().count("POLYDATA") == 1


def test_the_fill_reports_each_pour_to_the_runner(small_run):
    """The deck prints one line per pour, which the runner's progress reads: the pours count up
    from 1, and the fill stopped because the bed reached its target or the pours ran out."""
    marks = [m for m in map(PourMark.parse, (small_run / "log.screen").read_text().splitlines()) if m]
    assert [m.pour for m in marks] == list(range(1, len(marks) + 1))
    last = marks[-1]
    full = f"drumlig: pour {last.pour} found no room for a bead" in (small_run / "log.screen").read_text()
    assert last.top > last.target or last.pour == last.max_pours or full
    assert all(m.top <= last.target for m in marks[:-1])


def test_count_trim_keeps_the_count_whatever_the_pour(tmp_path, mesh_cache):
    """The count trim keeps bed_packing x the bed volume below h0 in beads, exactly, for a
    pour of 0.25 and of 0.12 by volume (a height trim's count follows the pour, and its stop
    rule was fooled by beads in flight at 0.10: docs/deck.md, "Fill")."""
    from drumlig.render.folder import render_run
    from drumlig.render.scene import small_scene

    counts = []
    for name, fill in (("dense", {"trim": "count"}), ("sparse", {"trim": "count", "insert_fraction": 0.12})):
        scene = small_scene().updated(fill=fill, numerics={"revolutions": 0.02})
        run = render_run(scene, tmp_path / name, mesh_cache=mesh_cache)
        proc = run_engine(run)  # one after the other: one engine at a time
        assert proc.returncode == 0, (run / "log.screen").read_text()[-2000:]
        bed = frames(run, "dumps/settled_*.bin")[0]
        d = scene.derive()
        assert bed.natoms == d.n_particles, (name, bed.natoms, d.n_particles)
        counts.append(bed.natoms)
        surface = surface_height(bed["y"], bed["radius"], 0.05, d.pipe_radius, scene.geometry.drum_length)
        assert abs(surface - d.h0) < 1.5 * d.diameter_mean, (name, surface, d.h0)
    assert counts[0] == counts[1]
