"""Shared fixtures: real LIGGGHTS runs of the small scene, made once per test session."""

from __future__ import annotations

import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from drumlig.render.scene import Output, small_scene
from drumlig.render.folder import render_run

HAVE_ENGINE = bool(shutil.which("liggghts") or shutil.which("lmp_liggghts"))
needs_engine = pytest.mark.skipif(not HAVE_ENGINE, reason="LIGGGHTS not installed")

#: The longest tests (engine runs of 10 s to 2.5 minutes; `pytest --durations=40` of
#: 2026-12-18), started first: with the suite spread over the cores (`-n auto`), a long test
#: started last keeps one core busy while the others have finished. The rest keep their order.
LONGEST_FIRST = (
    "test_stability_corners.py::",
    "test_regime.py::test_tiny_scene_call_has_margins",
    "test_runner.py::test_engine_lead_small_scene_kill_and_resume",
    "test_engine_render.py::test_settled_bed_surface",
    "test_campaign.py::test_killed_campaign_resumes_to_done",
    "test_heat.py::",
    "test_analysis.py::test_study_of_several_runs",
    "test_engine_render.py::test_count_trim_keeps_the_count",
    "test_paper_study.py::test_figures_exist",
    "test_stability.py::test_settling_check_on_the_small_run",
    "test_runner.py::test_engine_two_ranks",
    "test_integrity.py::test_real_run",
    "test_renewal.py::test_an_analysis_writes",
    "test_analysis.py::test_cache_force_and_option_change",
    "test_analysis.py::test_whole_chain",
    "test_campaign.py::test_run_many",
)


def pytest_collection_modifyitems(config, items):
    def rank(item) -> int:
        for i, part in enumerate(LONGEST_FIRST):
            if part in item.nodeid:
                return i
        return len(LONGEST_FIRST)

    items.sort(key=rank)  # stable: equal ranks keep the collection order


def engine_path() -> str:
    path = shutil.which("lmp_liggghts") or shutil.which("liggghts")
    if path is None:
        pytest.fail("LIGGGHTS is not installed: apt-get install liggghts (see README.md)")
    return path


def run_engine(run_dir: Path, deck: str = "deck.lmp", *args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    """Run a rendered deck in its folder, screen output to log.screen."""
    with open(run_dir / "log.screen", "w") as screen:
        return subprocess.run([engine_path(), "-in", deck, "-log", "log.liggghts", *args], cwd=run_dir,
                              stdout=screen, stderr=subprocess.STDOUT, timeout=timeout)


@pytest.fixture(scope="session")
def mesh_cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("meshes")


@pytest.fixture(scope="session")
def small_run(tmp_path_factory, mesh_cache) -> Path:
    """The small scene rendered and run for one revolution (about 10 s on one core)."""
    out = tmp_path_factory.mktemp("runs")
    run = render_run(small_scene(), out, mesh_cache=mesh_cache)
    proc = run_engine(run)
    assert proc.returncode == 0, (run / "log.screen").read_text()[-2000:]
    return run


def settle_only(beta: float, out: Path, cache: Path, mesh_dumps: bool = False, trim: str = "height") -> Path:
    """The small scene at ``beta``, rendered with a token rotation (the fill is what counts).

    ``trim="height"`` by default: the callers check that the still surface lands on h0, which
    only a height trim promises (a count trim keeps bed_packing x the bed volume)."""
    scene = small_scene(output=Output(mesh_dumps=mesh_dumps)).updated(
        fill={"beta": beta, "trim": trim}, numerics={"revolutions": 0.02})
    return render_run(scene, out, mesh_cache=cache)


#: The paper's drum radius (m) and its speed at 20 rpm (rad/s), for the synthetic section maps.
LAYER_RD = 0.2
LAYER_OMEGA = 2 * math.pi / 3


def section_map(slope, intercept, depth, u0=0.5, omega=LAYER_OMEGA, cell=0.008, rd=LAYER_RD, depth_slope=0.0):
    """A synthetic cross-section map (``SectionField.to_dataframe()``'s columns ``x, y, vx, vy``)
    whose flowing layer is known exactly: under the surface y = slope x + intercept the bed turns
    rigidly with the drum (counter-clockwise, ``omega`` rad/s), and a flowing layer adds a downhill
    velocity relative to it that falls linearly from ``u0`` (m/s) at the surface to zero at
    ``depth + depth_slope * a`` (m), ``a`` the distance along the surface from its point nearest
    the axis (positive uphill). Empty above the surface (one cell of margin, so that the surface
    interpolates) and outside the drum."""
    from drumlig.analyse.layer import surface_frame

    c = np.arange(-rd + cell / 2, rd, cell)
    x, y = (a.ravel() for a in np.meshgrid(c, c, indexing="ij"))
    p0, t, n, _ = surface_frame(slope, intercept)
    z = (x - p0[0]) * n[0] + (y - p0[1]) * n[1]
    along = -((x - p0[0]) * t[0] + (y - p0[1]) * t[1])
    inside = (z >= -cell) & (np.hypot(x, y) < rd)
    local = depth + depth_slope * along
    rel = u0 * np.clip(1 - z / local, 0, None) if depth else 0 * z
    vx, vy = -omega * y + rel * t[0], omega * x + rel * t[1]
    return pd.DataFrame({"x": x, "y": y, "vx": np.where(inside, vx, np.nan), "vy": np.where(inside, vy, np.nan)})
