"""Which engine drumlig runs: the user's choice (--engine, then $DRUMLIG_LIGGGHTS) wins over PATH."""

from __future__ import annotations

import os
import stat

import pytest

from drumlig.cli import main
from drumlig.engine import find_engine
from drumlig.errors import EngineError


def fake_binary(folder, name: str) -> str:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text("#!/bin/sh\necho 'FAKE LIGGGHTS'\n")
    path.chmod(path.stat().st_mode | stat.S_IXUSR)
    return str(path)


@pytest.fixture
def system_engine(tmp_path, monkeypatch):
    """A ``liggghts`` on PATH, as Debian's package puts one there."""
    path = fake_binary(tmp_path / "bin", "liggghts")
    monkeypatch.setenv("PATH", str(tmp_path / "bin") + os.pathsep + os.environ.get("PATH", ""))
    monkeypatch.delenv("DRUMLIG_LIGGGHTS", raising=False)
    return path


def test_path_is_used_without_a_choice(system_engine):
    assert find_engine() == system_engine


def test_environment_variable_wins_over_path(tmp_path, monkeypatch, system_engine):
    own = fake_binary(tmp_path / "own", "lmp_custom")
    monkeypatch.setenv("DRUMLIG_LIGGGHTS", own)
    assert find_engine() == own


def test_explicit_engine_wins_over_the_environment(tmp_path, monkeypatch, system_engine):
    monkeypatch.setenv("DRUMLIG_LIGGGHTS", fake_binary(tmp_path / "env", "lmp_env"))
    explicit = fake_binary(tmp_path / "cli", "lmp_cli")
    assert find_engine(explicit) == explicit


@pytest.mark.parametrize("source", ["explicit", "environment"])
def test_a_bad_choice_is_an_error_not_a_fall_back_to_path(tmp_path, monkeypatch, system_engine, source):
    missing = str(tmp_path / "nowhere" / "lmp")
    if source == "environment":
        monkeypatch.setenv("DRUMLIG_LIGGGHTS", missing)
        with pytest.raises(EngineError, match=r"\$DRUMLIG_LIGGGHTS=.*is not an executable"):
            find_engine()
    else:
        with pytest.raises(EngineError, match=r"--engine=.*is not an executable"):
            find_engine(missing)


def test_run_engine_option_is_checked_before_anything_runs(tmp_path, capsys, system_engine):
    run = tmp_path / "runs" / "r"
    run.mkdir(parents=True)
    (run / "scene.toml").write_text("")
    with pytest.raises(SystemExit) as exc:
        main(["run", str(run), "--engine", str(tmp_path / "nope"), "--quiet"])
    err = capsys.readouterr().err
    assert exc.value.code == 1 and err.startswith("drumlig: error: --engine=") and len(err.strip().splitlines()) == 1
    assert not (run / "status.json").exists()


def test_info_names_the_engine_and_the_presets(capsys, system_engine):
    main(["info"])
    out = capsys.readouterr().out
    assert f"engine: {system_engine}" in out and "FAKE LIGGGHTS" in out
    assert "draft:" in out and "fast:" in out and "standard:" in out and "paper:" in out and "cores:" in out
    # each preset with what the validation map measured of it (or that it has not been measured)
    from drumlig.render.fidelity import measured_worst_case

    draft = next(line for line in out.splitlines() if line.strip().startswith("draft:"))
    assert measured_worst_case("draft").removeprefix("fidelity draft: ") in draft
