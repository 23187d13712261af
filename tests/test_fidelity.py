"""Fidelity presets: what they set, what they leave, and that explicit options win."""

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest

from drumlig.errors import ConfigError
from drumlig.render.fidelity import FIDELITIES, apply_fidelity, fidelity_of
from drumlig.render.scene import DT_FRACTION_LIMIT, Scene, small_scene
from drumlig.render.record import RunRecord


def test_draft_is_a_slab_of_five_diameters_with_a_coarser_step():
    paper = Scene()
    draft = apply_fidelity(paper, "draft")
    assert draft.geometry.drum_length == pytest.approx(5 * 2 * paper.particles.radius)
    assert paper.geometry.ends == "plates" and draft.geometry.ends == "periodic"
    assert draft.numerics.rolling_friction > 0 == paper.numerics.rolling_friction
    assert draft.numerics.dt_fraction > paper.numerics.dt_fraction
    assert draft.derive().n_particles < paper.derive().n_particles / 3.9
    assert draft.id != paper.id


def test_fast_keeps_the_full_drum_and_its_plates_at_a_coarser_step():
    paper = Scene()
    fast = apply_fidelity(paper, "fast")
    assert (fast.geometry.drum_length, fast.geometry.ends) == (paper.geometry.drum_length, "plates")
    assert fast.numerics.dt_fraction == 2 * paper.numerics.dt_fraction and fast.numerics.rolling_friction == 0
    assert fast.numerics.revolutions == 3 < paper.numerics.revolutions
    assert fidelity_of(fast) == "fast" and fidelity_of(apply_fidelity(paper, "draft")) == "draft"
    # the draft's step on a full drum with rolling resistance is neither preset
    assert fidelity_of(fast.updated(numerics={"rolling_friction": 0.1})) == "custom"


def test_draft_never_lengthens_a_drum_shorter_than_its_slab():
    small = small_scene()
    assert apply_fidelity(small, "draft").geometry.drum_length == small.geometry.drum_length


def test_standard_is_the_defaults_and_every_preset_is_a_valid_safe_scene():
    assert apply_fidelity(Scene(), "standard") == Scene()
    for name in FIDELITIES:
        scene = apply_fidelity(Scene(), name)
        scene.validate()  # refuses an unsafe dt unless forced: no preset needs forcing
        assert scene.numerics.dt_fraction <= DT_FRACTION_LIMIT


def test_unknown_preset_names_the_allowed_ones():
    with pytest.raises(ConfigError, match="'ultra' is unknown; allowed: draft, fast, standard, paper"):
        apply_fidelity(Scene(), "ultra")


def test_explicit_options_override_the_preset(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "drumlig", "render", "--small", "--fidelity", "draft", "--dt-fraction", "0.15",
         "--out", "runs", "--name", "r"],
        cwd=tmp_path, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    record = RunRecord.load(tmp_path / "runs" / "r")
    assert record.inputs["numerics"]["dt_fraction"] == 0.15
    assert record.inputs["numerics"]["revolutions"] == 1.0  # capped at 3, never raised: the small scene's 1
    # a preset changed by an explicit option is no longer the preset that was measured
    assert record.fidelity == "custom" and record.run["fidelity"] == "custom"
    assert "custom fidelity" in result.stdout and "not measured" in result.stdout


def test_fidelity_label_is_read_from_the_inputs():
    paper = Scene()
    assert fidelity_of(paper) == "standard" and fidelity_of(small_scene()) == "standard"
    assert fidelity_of(apply_fidelity(paper, "draft")) == "draft"
    assert fidelity_of(apply_fidelity(small_scene(), "draft")) == "draft"  # a slab already short enough
    assert fidelity_of(apply_fidelity(paper, "paper")) == "paper"
    half = apply_fidelity(paper, "paper")
    half = half.replace(output=dataclasses.replace(half.output, ring_dumps_per_revolution=36))
    assert fidelity_of(half) == "custom"  # dt of the paper preset, dumps of the standard one
    rolling = paper.replace(numerics=dataclasses.replace(paper.numerics, rolling_friction=0.05))
    assert fidelity_of(rolling) == "custom"


def test_render_prints_the_measured_worst_case_of_its_preset(monkeypatch):
    import drumlig.render.fidelity as fid

    table = {"points_planned": 8, "presets": {
        "draft": {"points": 3, "speed_err": 0.123, "speed_spread": 0.011, "speed_point": "C2_rpm40_b0.5",
                  "packing_err": 0.041, "packing_spread": None, "packing_point": "C0_rpm20_b0.5",
                  "cpu_ratio_min": 7.9, "cpu_ratio_max": 12.4, "regime_agrees": 2},
        "standard": {"reference": True, "points": 3, "speed_floor": 0.02, "packing_floor": None}}}
    monkeypatch.setattr(fid, "_measured", lambda: table)
    line = fid.measured_worst_case("draft")
    assert "over 3 of 8 validation points" in line and "0.123" in line and "C2_rpm40_b0.5" in line
    assert "spread n/a" in line and "7.9-12.4x" in line and "2/3" in line
    assert "reference" in fid.measured_worst_case("standard") and "n/a" in fid.measured_worst_case("standard")
    assert "not measured" in fid.measured_worst_case("paper")
    table["presets"]["draft"].update(speed_beyond_noise=3, packing_beyond_noise=2)
    assert "beyond the noise at 3 (speed) and 2 (packing) of 3 points" in fid.measured_worst_case("draft")
    table["presets"]["draft"].update(speed_beyond_noise=0, packing_beyond_noise=0)
    assert "no measurable difference at any point" in fid.measured_worst_case("draft")


def _fidelity_map(monkeypatch):
    """bench/fidelity_map.py as a module (it is a script beside its helpers, not in the package)."""
    import importlib.util

    bench = Path(__file__).resolve().parents[1] / "bench"
    monkeypatch.syspath_prepend(str(bench))
    spec = importlib.util.spec_from_file_location("fidelity_map", bench / "fidelity_map.py")
    fmap = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "fidelity_map", fmap)  # its dataclasses look themselves up there
    spec.loader.exec_module(fmap)
    return fmap


def test_an_error_below_any_floor_is_not_measurable(monkeypatch):
    fmap = _fidelity_map(monkeypatch)
    nan = float("nan")

    def seed(speed, packing):
        return {"point": "P", "preset": "fast", "regime": "BF", "cpu_s": 100.0, "speed_err": speed,
                "packing_err": packing, **{k: 0.0 for k in fmap.SUMMED if k not in ("cpu_s", "speed_err", "packing_err")}}

    floor = {"ref_rev_speed_spread": 0.016, "ref_rev_packing_spread": 0.024, "ref_seed_speed_err": nan}
    one = fmap.summary_row([seed(0.015, 0.030)], 400.0, "BF", floor)
    # one seed: no seed spread, no reference seed difference; the revolution spread still counts
    assert one["speed_measurable"] is False and one["packing_measurable"] is True
    two = fmap.summary_row([seed(0.001, 0.03), seed(0.03, 0.03)], 400.0, "BF", floor)
    assert two["speed_measurable"] is False  # mean 0.0155 within its own seed spread 0.0205
    far = fmap.summary_row([seed(0.10, 0.03), seed(0.12, 0.03)], 400.0, "BF", floor)
    assert far["speed_measurable"] is True  # 0.11 against a seed spread of 0.014
    assert two["cpu_ratio"] == 4.0 and two["regime_agrees"] is True
    assert "not measurable" in fmap.markdown([one]) and "4.0" in fmap.markdown([two])
    # and so does the run's own revolution spread: 0.02 below its 0.025, above the reference's 0.016
    noisy = fmap.summary_row([dict(seed(0.020, 0.030), speed_rev_spread=0.025)], 400.0, "BF", floor)
    quiet = fmap.summary_row([dict(seed(0.020, 0.030), speed_rev_spread=0.010)], 400.0, "BF", floor)
    assert noisy["speed_measurable"] is False and quiet["speed_measurable"] is True


def test_the_bench_writes_what_render_reads(tmp_path, monkeypatch):
    import json

    import drumlig.render.fidelity as fid

    fmap = _fidelity_map(monkeypatch)
    nan = float("nan")
    rows = [{"point": p, "preset": "draft", "speed_err": e, "speed_err_spread": 0.01, "packing_err": k,
             "packing_err_spread": nan, "cpu_ratio": r, "regime_agrees": a}
            for p, e, k, r, a in (("A", 0.05, 0.06, 9.0, True), ("B", 0.12, 0.02, 11.0, False))]
    rows.append({"point": "A", "preset": "standard", "ref_seed_speed_err": 0.03, "ref_seed_packing_err": 0.01})
    data = json.loads(json.dumps(fmap.measured(rows)))  # what the file holds: no NaN survives
    draft = data["presets"]["draft"]
    assert (draft["speed_point"], draft["packing_point"]) == ("B", "A")
    assert draft["packing_spread"] is None and (draft["cpu_ratio_min"], draft["cpu_ratio_max"]) == (9.0, 11.0)
    assert draft["regime_agrees"] == 1 and data["presets"]["standard"]["speed_floor"] == 0.03
    monkeypatch.setattr(fid, "_measured", lambda: data)
    assert "speed profile error 0.12" in fid.measured_worst_case("draft")


def test_scene_file_then_preset_then_explicit_options(tmp_path):
    from drumlig.render.build import scene_from_options

    (tmp_path / "s.toml").write_text("[numerics]\ndt_fraction = 0.05\nrevolutions = 2.0\n[geometry]\ndrum_length = 0.3\n")
    file_only = scene_from_options(scene_file=str(tmp_path / "s.toml"))
    assert file_only.numerics.dt_fraction == 0.05
    draft = scene_from_options(scene_file=str(tmp_path / "s.toml"), fidelity="draft")
    assert draft.numerics.dt_fraction == 0.2            # the preset beats the file
    assert draft.numerics.revolutions == 2.0            # a cap never raises the file's value
    assert draft.geometry.drum_length == pytest.approx(0.04)
    explicit = scene_from_options(scene_file=str(tmp_path / "s.toml"), fidelity="draft", drum_length=0.1,
                                  numerics={"dt_fraction": 0.1})
    assert explicit.geometry.drum_length == 0.1 and explicit.numerics.dt_fraction == 0.1
    # the slab is five diameters of the beads asked for, not of the file's
    fine = scene_from_options(fidelity="draft", radius=0.002)
    assert fine.geometry.drum_length == pytest.approx(5 * 2 * 0.002)


def test_sweep_renders_the_grid_at_the_preset(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "drumlig", "sweep", "--small", "--beta", "0,0.5", "--fidelity", "draft",
         "--out", "runs", "--quiet"], cwd=tmp_path, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert "rendered 2" in result.stdout
    for run in (tmp_path / "runs").iterdir():
        inputs = RunRecord.load(run).inputs
        assert inputs["geometry"]["ends"] == "periodic" and inputs["numerics"]["dt_fraction"] == 0.2
    bad = subprocess.run([sys.executable, "-m", "drumlig", "sweep", "--small", "--beta", "0", "--fidelity", "x",
                          "--out", "runs2"], cwd=tmp_path, capture_output=True, text=True)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
    assert "'x' is not one of 'draft', 'fast', 'standard', 'paper'" in bad.stderr
    assert not (tmp_path / "runs2").exists()


def test_the_map_reads_a_run_back_from_its_archive_when_the_folder_is_gone(small_run, tmp_path, monkeypatch):
    import json
    import shutil

    import pandas as pd

    from drumlig.analyse.per_run import analyse_run

    fmap = _fidelity_map(monkeypatch)
    job = fmap.plan()[0]
    folder = fmap.folder_of(tmp_path / "study", job)
    shutil.copytree(small_run, folder)
    analyse_run(folder, force=True)
    (folder / "status.json").write_text(json.dumps({"state": "done", "cpu_time_s": 12.5, "np": 1, "cwd": str(folder)}))
    archive = tmp_path / "archive"

    live = fmap.load_run(tmp_path / "study", job, archive, keep=True)
    shutil.rmtree(folder)
    kept = fmap.load_run(tmp_path / "study", job, archive)

    assert kept is not None and kept["cpu_run"] == live["cpu_run"] == 12.5
    pd.testing.assert_frame_equal(kept["profile"], live["profile"])
    assert kept["regime"] == live["regime"] and kept["zones"] == live["zones"]
    kept_files = [f for f in (archive / job.name).rglob("*") if f.is_file()]
    assert sum(f.stat().st_size for f in kept_files) < 100_000
    # the archive names no path of the machine that ran it
    assert not any(str(tmp_path) in f.read_text() for f in kept_files)
    assert "RUNS/" + job.name in (archive / job.name / "status.json").read_text()
    assert fmap.load_run(tmp_path / "study", job, tmp_path / "elsewhere") is None
    # and the runner does not run it again: a lost folder whose run is archived is done
    monkeypatch.setattr(fmap, "ARCHIVE", archive)
    assert fmap.do_job(tmp_path / "study", job, 1) == "done (archived)"
    assert not folder.exists()
