"""Fidelity presets: what they set, what they leave, and that explicit options win."""

import subprocess
import sys

import pytest

from drumlig.errors import ConfigError
from drumlig.fidelity import FIDELITIES, apply_fidelity
from drumlig.scene import DT_FRACTION_LIMIT, Scene, small_scene
from drumlig.workspace import RunRecord


def test_draft_is_a_slab_of_five_diameters_with_a_coarser_step():
    paper = Scene()
    draft = apply_fidelity(paper, "draft")
    assert draft.geometry.drum_length == pytest.approx(5 * 2 * paper.particles.radius)
    assert paper.geometry.ends == "plates" and draft.geometry.ends == "periodic"
    assert draft.numerics.rolling_friction > 0 == paper.numerics.rolling_friction
    assert draft.numerics.dt_fraction > paper.numerics.dt_fraction
    assert draft.derive().n_particles < paper.derive().n_particles / 3.9
    assert draft.id != paper.id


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
    with pytest.raises(ConfigError, match="'ultra' is unknown; allowed: draft, standard, paper"):
        apply_fidelity(Scene(), "ultra")


def test_explicit_options_override_the_preset(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "drumlig", "render", "--small", "--fidelity", "draft", "--dt-fraction", "0.15",
         "--out", "runs", "--name", "r"],
        cwd=tmp_path, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    inputs = RunRecord.load(tmp_path / "runs" / "r").inputs
    assert inputs["numerics"]["dt_fraction"] == 0.15
    assert inputs["numerics"]["revolutions"] == FIDELITIES["draft"].numerics["revolutions"]
