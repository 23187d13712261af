"""Fast versions of the stability matrix (``bench/stability_matrix.py``): tiny scenes at corners of
the paper's space, run by the real engine at the largest time step render admits.

Each must lose no bead, keep every centre out of the pipe and keep the kinetic energy bounded:
every revolution's mean within a factor 2 of the rigid rotation's. Steadiness between
revolutions is judged by the bench over larger beds: a hundred beads slumping at Fr 0.0224
scatter by 10 to 30 % from one revolution to the next (measured), which is avalanches, not
the integrator. Overlaps are only bounded loosely here (a tenth of a
diameter): the paper's 1 % is a warning drumlig reports, not a stability limit (its soft walls
miss it even at small time steps, see docs/fidelity.md).
"""

from __future__ import annotations

import concurrent.futures as cf

import pytest

from drumlig.run.local import LocalRunner
from drumlig.render.scene import DT_FRACTION_LIMIT, Geometry, Motion, small_scene
from drumlig.run.stability import stability_report
from drumlig.render.folder import render_run

pytestmark = pytest.mark.engine

#: (name, drum radius m, configuration, Froude number, beta, revolutions); Rd 0.1 m for C3 keeps
#: its pipe (6.7 mm) wider than a bead's radius; the slow corner's revolution is 4 times as long
#: as a fast one's, so it turns two (one skipped as transient) where those turn three
CORNERS = [
    ("C0_slow_low", 0.05, "C0", 0.0224, -1.0, 2.0),
    ("C0_fast_high", 0.05, "C0", 0.357, 2.0, 3.0),
    ("C3_fast_high", 0.1, "C3", 0.357, 2.0, 3.0),
]


def corner_scene(radius: float, cfg: str, froude: float, beta: float, revolutions: float):
    scene = small_scene(geometry=Geometry.from_config(cfg, drum_radius=radius, drum_length=0.024),
                        motion=Motion(froude=froude))
    # the walls of a real run (48 facets around a circle), not the small scene's cheaper 24:
    # the largest time step is admitted for those (at 24 a bead of C0_fast_high once overlapped
    # the pipe by 14 % of a diameter, over the 10 % below)
    numerics = {"dt_fraction": DT_FRACTION_LIMIT, "mesh_size": 0.008, "min_segments": 48,
                "revolutions": revolutions, "transient_revolutions": 1.0}
    return scene.updated(fill={"beta": beta}, numerics=numerics)


@pytest.fixture(scope="module")
def corner_reports(tmp_path_factory, mesh_cache):
    out = tmp_path_factory.mktemp("corners")
    # gmsh is not thread-safe: render one after the other, run two at a time
    runs = {name: render_run(corner_scene(*params), out, name=name, mesh_cache=mesh_cache)
            for name, *params in CORNERS}

    def run(name):
        LocalRunner(handle_signals=False).run(runs[name])
        return name, stability_report(runs[name], write=False)

    with cf.ThreadPoolExecutor(max_workers=2) as pool:
        return dict(pool.map(run, runs))


@pytest.mark.parametrize("name", [c[0] for c in CORNERS])
def test_corner_is_stable_at_the_largest_admitted_time_step(corner_reports, name):
    report = corner_reports[name]
    assert report["state"] == "done"
    assert report["time_step"]["dt_over_tc"] == pytest.approx(DT_FRACTION_LIMIT)
    atoms, ov, ke = report["atoms"], report["overlaps"], report["kinetic_energy"]
    assert atoms["lost"] == 0 and atoms["at_rotation_start"] > 50
    assert ov["inside_pipe"] == 0 and ov["outside_drum"] == 0 and ov["beyond_plates"] == 0
    assert max(ov[k] for k in ("pair_max_fraction", "drum_max_fraction", "pipe_max_fraction")) < 0.1
    assert ke["last_max_over_rigid"] < 10
    means = [rev["mean"] / ke["rigid_rotation_ke"] for rev in ke["per_revolution"]]
    revolutions = next(c[-1] for c in CORNERS if c[0] == name)
    assert len(means) == revolutions and all(0.5 < m < 2 for m in means), means
