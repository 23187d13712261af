"""``drumlig render`` from the command line: one line per bad input, nothing written; exit 1 for a
bad value, 2 (click's convention) for a command line that does not parse."""

import subprocess
import sys

import pytest

from drumlig.render.record import RunRecord


def drumlig(*args, cwd):
    return subprocess.run([sys.executable, "-m", "drumlig", *args], cwd=cwd, capture_output=True, text=True)


@pytest.mark.parametrize(
    "args,match",
    [
        (["--fr", "0"], "Froude number 0.0 must be > 0"),
        (["--fr", "1.5"], "centrifuge"),
        (["--beta", "12"], "outside the drum"),

        (["--radius", "-0.004"], "radius=-0.004"),
        (["--ratio", "1.02"], "does not fit"),
        (["--dt-fraction", "0.6"], "stable limit"),
        (["--fr", "0.1", "--rpm", "20"], "either --fr or --rpm"),


        (["--scene", "missing.toml"], "does not exist"),

    ],
)
def test_bad_input(tmp_path, args, match):
    assert_refused(drumlig("render", "--out", "runs", *args, cwd=tmp_path), 1, match, tmp_path)


@pytest.mark.parametrize(
    "args,match",
    [
        (["--cfg", "C9"], "'C9' is not one of"),
        (["--fr", "fast"], "'fast' is not a valid float"),
        (["--ends", "open"], "'open' is not one of 'plates', 'periodic'"),
        (["--mixing-rule", "max"], "'max' is not one of 'mean', 'min_angle'"),
        (["--fidelity", "ultra"], "'ultra' is not one of 'draft', 'fast', 'standard', 'paper'"),
        (["--colour", "red"], "No such option '--colour'"),
    ],
)
def test_command_line_that_does_not_parse_exits_2(tmp_path, args, match):
    assert_refused(drumlig("render", "--out", "runs", *args, cwd=tmp_path), 2, match, tmp_path)


def assert_refused(result, code, match, tmp_path):
    assert result.returncode == code, result.stderr
    assert match in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert result.stderr.startswith("drumlig: error:") and "Traceback" not in result.stderr
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())


def test_cfg_is_case_insensitive(tmp_path):
    ok = drumlig("render", "--fr", "0.134", "--beta", "0.5", "--cfg", "c2", "--small", cwd=tmp_path)
    assert ok.returncode == 0, ok.stderr
    assert RunRecord.load(tmp_path / "runs" / "C2_fr0.134_b0.50").inputs["geometry"]["config"] == "C2"


def test_render_writes_a_complete_folder_and_refuses_to_overwrite(tmp_path):
    ok = drumlig("render", "--fr", "0.134", "--beta", "0.5", "--cfg", "C2", cwd=tmp_path)
    assert ok.returncode == 0, ok.stderr
    run = tmp_path / "runs" / "C2_fr0.134_b0.50"
    for name in ("deck.lmp", "resume.lmp", "scene.toml", "meshes/drum.stl", "meshes/pipe.stl", "meshes/plate0.stl"):
        assert (run / name).is_file(), name
    record = RunRecord.load(run)
    assert record.derived.froude == pytest.approx(0.134)
    assert record.inputs["fill"]["beta"] == 0.5
    assert record.run["drumlig"]
    before = (run / "scene.toml").read_text()
    again = drumlig("render", "--fr", "0.134", "--beta", "0.5", "--cfg", "C2", cwd=tmp_path)
    assert again.returncode == 0 and "already rendered from this scene" in again.stdout and "nothing to do" in again.stdout
    assert (run / "scene.toml").read_text() == before  # a no-op: not even re-rendered
    other = drumlig("render", "--fr", "0.134", "--beta", "0.6", "--cfg", "C2", "--name", run.name, cwd=tmp_path)
    assert other.returncode == 1 and "--force" in other.stderr  # another scene in that folder
    forced = drumlig("render", "--fr", "0.134", "--beta", "0.5", "--cfg", "C2", "--force", cwd=tmp_path)
    assert forced.returncode == 0
    (run / "status.json").write_text("{}")
    refused = drumlig("render", "--fr", "0.134", "--beta", "0.5", "--cfg", "C2", "--force", cwd=tmp_path)
    assert refused.returncode == 1 and "holds results" in refused.stderr
    # No temporary folder is left behind by any of these.
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == ["C2_fr0.134_b0.50"]


def test_rpm_and_scene_file(tmp_path):
    (tmp_path / "s.toml").write_text("[geometry]\nconfig = \"C3\"\n[fill]\nbeta = -0.5\n")
    result = drumlig("render", "--scene", "s.toml", "--rpm", "20", "--out", "runs", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    run = next((tmp_path / "runs").iterdir())
    record = RunRecord.load(run)
    assert record.derived.rpm == pytest.approx(20)
    assert record.inputs["geometry"]["ratio"] == 15.0
