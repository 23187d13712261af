"""Tests of drumlig.run.campaign: sweep grids, rendering a sweep, the cost model, and running a
folder of runs (real tiny LIGGGHTS runs: a failure among them, a campaign killed mid-way)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import needs_engine
from drumlig.run import campaign, cost
from drumlig.run.cost import DEFAULT_COST_MODEL, CostModel, estimate_cost, estimate_fill, loop_samples, run_cost
from drumlig.render.grid import GridPoint, cartesian_grid, grid_from_toml, parse_names, parse_values, scene_from_table
from drumlig.run.campaign import run_many
from drumlig.render.build import scene_from_options
from drumlig.errors import ConfigError, RunFolderError
from drumlig.run.state import read_status, run_state
from drumlig.render.scene import CONFIGS, Fill, Scene, small_scene
from drumlig.render.record import RunRecord
from drumlig.render.folder import render_run


#: ~5-10 s runs: the small scene with a token rotation and a short settle.
TINY = {"settle_time": 0.1, "revolutions": 0.05}


def tiny_scene(**fill) -> Scene:
    return small_scene().updated(numerics=TINY, fill=fill)


# ============================================================================================
# grid parsing
# ============================================================================================


def test_parse_lists_and_inclusive_ranges():
    assert parse_values("10,20,30,40", "--rpm") == [10, 20, 30, 40]
    assert parse_values("-1:2:0.5", "--beta") == [-1, -0.5, 0, 0.5, 1, 1.5, 2]
    tenths = parse_values("0:1:0.1")
    assert len(tenths) == 11 and tenths[3] == 0.3 and tenths[-1] == 1.0  # no 0.30000000000000004
    assert parse_values("0:1:0.3") == [0, 0.3, 0.6, 0.9]  # 1 is not on the grid
    assert parse_values("2:0:-1") == [2, 1, 0]
    assert parse_values("0, 0.5:1.5:0.5, 3") == [0, 0.5, 1, 1.5, 3]
    assert parse_values("1,1,2") == [1, 2]
    assert parse_values([0.1, 0.2]) == [0.1, 0.2]
    assert str(parse_values("-0:0:1")[0]) == "0.0"


@pytest.mark.parametrize("text,match", [
    ("1:2", "start:stop:step"),
    ("1:2:0", "step 0"),
    ("2:1:0.5", "never reaches"),
    ("a,2", "'a' is not a number"),
    ("1,,2", "empty item"),
    ("", "no values"),
    ("nan", "finite"),
    ("0:1e9:1", "typo"),
])
def test_parse_values_errors(text, match):
    with pytest.raises(ConfigError, match=match):
        parse_values(text, "--beta")


def test_parse_names():
    assert parse_names("C0,C1, C2", "--cfg", CONFIGS) == ["C0", "C1", "C2"]
    with pytest.raises(ConfigError, match="'C9' is unknown; allowed: C0, C1, C2, C3"):
        parse_names("C0,C9", "--cfg", CONFIGS)


def test_cartesian_grid_order_and_size():
    points = cartesian_grid({"cfg": ["C0", "C1", "C2", "C3"], "fr": None, "rpm": [10, 20, 30, 40],
                             "beta": parse_values("-1:2:0.5")})
    assert len(points) == 4 * 4 * 7
    assert points[0].options == {"cfg": "C0", "rpm": 10, "beta": -1}
    assert points[1].options == {"cfg": "C0", "rpm": 10, "beta": -0.5}  # last axis fastest
    assert points[-1].options == {"cfg": "C3", "rpm": 40, "beta": 2}
    assert points[5].label == "cfg=C0 rpm=10 beta=1.5"
    assert cartesian_grid({"beta": None}) == [GridPoint({}, index=0)]


def test_grid_file(tmp_path):
    path = tmp_path / "grid.toml"
    path.write_text("""
[[scene]]
name = "slow_c1"
geometry = { config = "C1" }
motion = { rpm = 10 }
fill = { beta = 0.5 }

[[scene]]
fill = { beta = 1.0 }
numerics = { revolutions = 2.0 }
""")
    points = grid_from_toml(path)
    assert [p.name for p in points] == ["slow_c1", None]
    base = small_scene()
    s0 = scene_from_table(base, points[0].table)
    assert s0.geometry.config == "C1" and s0.geometry.ratio == CONFIGS["C1"]
    assert s0.geometry.drum_radius == base.geometry.drum_radius  # laid over the base
    assert s0.motion.froude == pytest.approx(0.05 * (10 * 2 * 3.141592653589793 / 60) ** 2 / 9.81)
    s1 = scene_from_table(base, points[1].table)
    assert s1.fill.beta == 1.0 and s1.numerics.revolutions == 2.0 and s1.numerics.mesh_size == base.numerics.mesh_size

    for text, match in [("x = 1", "list of scene tables"), ("[[scene]]\nname = 'a/b'", "plain folder name"),
                        ("[[scene]]\nfill = {beta = 1}\n[other]\na = 1", "unknown top-level key"), ("[[scene", "not valid TOML")]:
        path.write_text(text)
        with pytest.raises(ConfigError, match=match):
            grid_from_toml(path)
    with pytest.raises(ConfigError, match="does not exist"):
        grid_from_toml(tmp_path / "missing.toml")


# ============================================================================================
# sweep: render, skip invalid, skip existing, refuse a different scene
# ============================================================================================


def small_builder(**fixed):
    def build(options):
        return scene_from_options(small=True, numerics={"revolutions": 0.05, "settle_time": 0.1}, **fixed, **options)
    return build


def test_sweep_renders_reports_invalid_and_skips_existing(tmp_path, mesh_cache):
    points = cartesian_grid({"cfg": ["C0"], "rpm": [10, 20], "beta": [0.5, 3.0]})
    out = tmp_path / "runs"
    report = campaign.sweep(points, small_builder(), out, mesh_cache=mesh_cache)
    assert report.counts() == {"rendered": 2, "invalid": 2}
    invalid = report.with_status("invalid")
    assert all("beta=3.0" in e.reason and "allowed |beta| < 2.76" in e.reason for e in invalid)
    assert {e.point.options["rpm"] for e in invalid} == {10, 20}
    for e in report.rendered:
        assert RunRecord.load(e.path).id == e.scene_id
    assert report.estimate.n_runs == 2 and report.pending_estimate.n_runs == 2

    # same grid again: everything that exists is skipped, nothing is touched
    mtimes = {e.path: (e.path / "scene.toml").stat().st_mtime_ns for e in report.rendered}
    again = campaign.sweep(points, small_builder(), out, mesh_cache=mesh_cache)
    assert again.counts() == {"exists": 2, "invalid": 2}
    assert {e.path: (e.path / "scene.toml").stat().st_mtime_ns for e in again.with_status("exists")} == mtimes
    assert again.estimate.n_runs == 2  # existing runs still count in the grid's cost

    # a superset grid renders only the new points
    more = campaign.sweep(cartesian_grid({"cfg": ["C0"], "rpm": [10, 20, 30], "beta": [0.5]}), small_builder(), out,
                          mesh_cache=mesh_cache)
    assert more.counts() == {"rendered": 1, "exists": 2}


def test_sweep_refuses_a_folder_holding_another_scene(tmp_path, mesh_cache):
    out = tmp_path / "runs"
    other = render_run(small_scene(fill=Fill(beta=1.0)), out, name="taken", mesh_cache=mesh_cache)
    before = (other / "scene.toml").read_text()
    (out / "junk").mkdir()
    grid = tmp_path / "grid.toml"
    grid.write_text('[[scene]]\nname = "taken"\nfill = { beta = 0.5 }\n\n'
                    '[[scene]]\nname = "junk"\nfill = { beta = 0.25 }\n\n'
                    '[[scene]]\nname = "fresh"\nfill = { beta = 0.75 }\n'
                    '[[scene]]\nfill = { beta = 0.75 }\n')
    report = campaign.sweep(grid_from_toml(grid), small_builder(), out, mesh_cache=mesh_cache)
    assert [e.status for e in report.entries] == ["conflict", "conflict", "rendered", "duplicate"]
    taken = report.entries[0]
    assert f"holds scene {RunRecord.load(other).id}, not {taken.scene_id}" in taken.reason
    assert "not a run folder" in report.entries[1].reason
    assert (other / "scene.toml").read_text() == before
    assert not any((out / "junk").iterdir())


def test_sweep_tells_apart_scenes_sharing_a_default_name(tmp_path, mesh_cache):
    # the default name shows cfg, Fr and beta only: two seeds share it
    points = [GridPoint({"beta": 0.5}, index=0), GridPoint({"beta": 0.5, "seed": 10009}, index=1)]

    def build(options):
        options = dict(options)
        seed = options.pop("seed", None)
        return scene_from_options(small=True, numerics={"seed": seed}, **options)

    report = campaign.sweep(points, build, tmp_path / "runs", mesh_cache=mesh_cache, dry_run=True)
    a, b = report.entries
    assert a.status == b.status == "would render"
    assert b.path.name == f"{a.path.name}_{b.scene_id[:8]}"
    assert not (tmp_path / "runs").exists()


def test_sweep_cli_counts_and_estimate(tmp_path):
    cmd = [sys.executable, "-m", "drumlig", "sweep", "--small", "--rpm", "10,20", "--beta", "-1:3:2",
           "--cfg", "C0", "--out", "runs", "--dry-run"]
    res = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert "would render 4, skipped 2 (2 invalid) of 6 grid point(s)" in res.stdout
    assert "skipped (invalid): cfg=C0 rpm=10 beta=3: beta=3.0 puts the bed surface" in res.stdout
    assert "CPU estimate:" in res.stdout and "particle-steps/s/core" in res.stdout
    bad = subprocess.run(cmd[:-1] + ["--cfg", "C9"], cwd=tmp_path, capture_output=True, text=True)
    assert bad.returncode == 1 and "'C9' is unknown" in bad.stderr and "Traceback" not in bad.stderr


# ============================================================================================
# cost model
# ============================================================================================


def test_cost_monotone_in_runs_and_work():
    scenes = [small_scene(fill=Fill(beta=b)) for b in (-0.5, 0.0, 0.5, 1.0)]
    totals = [estimate_cost(scenes[:k]).cpu_seconds for k in range(5)]
    assert totals[0] == 0
    assert all(a < b for a, b in zip(totals, totals[1:]))
    est = estimate_cost(scenes)
    assert est.n_runs == 4 and est.cpu_hours == pytest.approx(est.cpu_seconds / 3600)
    assert est.wall_seconds(2) == pytest.approx(est.cpu_seconds / 2)
    one = run_cost(small_scene())
    longer = run_cost(small_scene().updated(numerics={"revolutions": 2.0}))
    assert longer.rotation_steps == pytest.approx(2 * one.rotation_steps, abs=2)
    assert longer.cpu_seconds > one.cpu_seconds
    # more beads (a fuller drum) cost more per step
    assert run_cost(small_scene(fill=Fill(beta=1.5))).particle_steps > run_cost(small_scene(fill=Fill(beta=-1))).particle_steps


def test_cost_model_matches_the_measured_small_run():
    # measured on this machine (drumlig.run.cost.MEASUREMENTS): 8.9 CPU s, 14 pours, by the
    # small scene of then (48 facets around a circle, overfill 2)
    old = small_scene().updated(fill={"overfill": 2.0}, numerics={"mesh_size": 0.008, "min_segments": 48})
    assert 5 < run_cost(old).cpu_seconds < 15
    assert 8 <= estimate_fill(old).stages <= 18
    # today's small scene (overfill 1) poured 8 times at both seeds of bench/small_scene.py
    assert 5 <= estimate_fill(small_scene()).stages <= 11
    paper = run_cost(Scene())
    assert 15_000 < paper.n_particles < 30_000
    # ~3e6 particle-steps/s/core (docs/engine.md): rotation of a paper drum within 30 % of it
    rot_s = DEFAULT_COST_MODEL.seconds("rotation", paper.rotation_steps, paper.n_particles * paper.rotation_steps)
    assert rot_s == pytest.approx(paper.n_particles * paper.rotation_steps / 3e6, rel=0.3)
    assert "MEASUREMENTS" in DEFAULT_COST_MODEL.provenance and "3.59e6" in cost.MEASUREMENTS


def test_loop_samples():
    text = ("Loop time of 0.5 on 1 procs for 1000 steps with 50 atoms, finish time x\n"
            "Loop time of 6.45e-07 on 1 procs for 0 steps with 182 atoms\n"
            "Loop time of 7.05 on 2 procs for 15270 steps with 182 atoms\n")
    assert loop_samples(text) == [(0.5, 1, 1000, 50), (7.05, 2, 15270, 182)]
    m = CostModel(1e6, 1e-5, 1e6, 1e-4)
    assert m.seconds("fill", 10, 1e6) == pytest.approx(1.0001)
    assert m.seconds("rotation", 10, 1e6) == pytest.approx(1.001)
    # a particle-step's cost grows with the time-step fraction (4x longer, 4^0.5 x dearer); the
    # per-step overhead does not
    m2 = CostModel(1e6, 0.0, 1e6, 0.1, dt_exponent=0.5)
    assert m2.seconds("rotation", 10, 1e6, dt_fraction=0.4) == pytest.approx(1.0 + 2.0)
    assert m2.seconds("rotation", 10, 1e6, dt_fraction=0.1) == pytest.approx(1.0 + 1.0)


def test_cost_estimate_follows_the_fidelity_preset():
    from drumlig.render.fidelity import apply_fidelity

    standard, draft = run_cost(Scene()), run_cost(apply_fidelity(Scene(), "draft"))
    # the draft's beads (1/4), steps (1/2 x 3/4) and dearer particle-steps (2^0.43): measured
    # 11x less CPU than the paper preset (docs/fidelity.md), about 7x less than the standard one
    assert 5 < standard.cpu_seconds / draft.cpu_seconds < 10
    small = small_scene()
    assert run_cost(apply_fidelity(small, "draft")).cpu_seconds < run_cost(small).cpu_seconds


# ============================================================================================
# many runs (real engine)
# ============================================================================================


def test_cores_are_checked(tmp_path):
    cores = os.cpu_count() or 1
    with pytest.raises(ConfigError, match="--force-cores"):
        run_many(tmp_path, jobs=cores + 1, np=1)
    with pytest.raises(ConfigError, match=r"--np must be >= 1"):
        run_many(tmp_path, jobs=1, np=0)
    with pytest.raises(RunFolderError, match="holds no run folders"):
        run_many(tmp_path, jobs=1, np=1)
    with pytest.raises(RunFolderError):
        run_many(tmp_path / "nope", jobs=1)


@pytest.fixture(scope="module")
def tiny_runs(tmp_path_factory, mesh_cache) -> Path:
    """Two tiny rendered (not run) folders to copy per test."""
    out = tmp_path_factory.mktemp("tiny")
    render_run(tiny_scene(beta=0.5), out, name="a", mesh_cache=mesh_cache)
    render_run(tiny_scene(beta=0.0), out, name="b", mesh_cache=mesh_cache)
    return out


def fresh_copy(tiny_runs: Path, tmp_path: Path) -> Path:
    root = tmp_path / "runs"
    shutil.copytree(tiny_runs, root)
    return root


@needs_engine
def test_run_many_one_failure_does_not_stop_the_other(tiny_runs, tmp_path):
    root = fresh_copy(tiny_runs, tmp_path)
    deck = root / "a" / "deck.lmp"
    deck.write_text(deck.read_text().replace("create_box", "this_is_not_a_command 1\ncreate_box", 1))
    events = []
    result = run_many(root, jobs=2, np=1, progress=events.append)
    by_name = {o.run_dir.name: o for o in result.outcomes}
    assert by_name["b"].status == "done", by_name["b"]
    assert by_name["a"].status == "failed"
    assert "Unknown command" in by_name["a"].reason and "this_is_not_a_command" in by_name["a"].reason
    assert [o.run_dir.name for o in result.failures] == ["a"]
    assert not result.ok and not result.interrupted
    assert run_state(root / "b").state == "done" and any((root / "b" / "dumps").glob("ring_*"))
    kinds = [e.kind for e in events]
    assert kinds[0] == "plan" and kinds.count("start") == 2 and kinds.count("finish") == 2
    assert any(e.kind == "progress" and e.progress.phase == "rotating" for e in events)

    # again: done skipped, the failure listed from its record and not retried
    again = run_many(root, jobs=2, np=1)
    by_name = {o.run_dir.name: o for o in again.outcomes}
    assert by_name["b"].status == "skipped" and by_name["b"].reason == "already done"
    assert by_name["a"].status == "failed" and "failed earlier" in by_name["a"].reason
    assert "Unknown command" in by_name["a"].reason

    # the CLI lists the failure with its reason and exits 1
    cli = subprocess.run([sys.executable, "-m", "drumlig", "run", str(root), "--jobs", "2"], capture_output=True, text=True)
    assert cli.returncode == 1, cli.stderr
    assert "1 failed, 1 skipped" in cli.stdout and "1 failure(s):" in cli.stdout
    assert f"{root / 'a'}: failed earlier" in cli.stdout and "Traceback" not in cli.stderr


def _wait_for(predicate, timeout: float, what: str) -> None:
    t0 = time.monotonic()
    while not predicate():
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.1)


def _rotating(run_dir: Path) -> bool:
    rec = read_status(run_dir) or {}
    return rec.get("phase") == "rotating" and rec.get("state") == "running" \
        and (run_dir / "restart" / "drumlig.0.restart").is_file()


@needs_engine
def test_killed_campaign_resumes_to_done(tiny_runs, tmp_path, mesh_cache):
    root = tmp_path / "runs"
    root.mkdir()
    shutil.copytree(tiny_runs / "a", root / "a")
    # b turns longer, so that the kill lands in its rotation, after a's end
    render_run(small_scene().updated(numerics={"settle_time": 0.1}), root, name="b", mesh_cache=mesh_cache)
    proc = subprocess.Popen([sys.executable, "-m", "drumlig", "run", str(root), "--jobs", "1", "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    try:
        _wait_for(lambda: run_state(root / "a").state == "done", 120, "run a to finish")
        _wait_for(lambda: _rotating(root / "b"), 120, "run b to rotate")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    rec = read_status(root / "b")
    assert rec["state"] == "running"  # the runner died without recording an end
    engine = rec.get("engine_pid")
    _wait_for(lambda: not engine or not Path(f"/proc/{engine}").exists()
              or Path(f"/proc/{engine}/stat").read_text().split(") ")[1][0] == "Z", 30, "the engine to die with its runner")
    assert run_state(root / "b").state == "killed"

    result = run_many(root, jobs=1, np=1)
    by_name = {o.run_dir.name: o for o in result.outcomes}
    assert by_name["a"].status == "skipped"
    assert by_name["b"].status == "done" and by_name["b"].action == "resume", by_name["b"]
    status = read_status(root / "b")
    assert status["state"] == "done" and status["resumed_from"]
    assert status["last_step"] == status["steps_total"]
