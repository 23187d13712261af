"""Deck rendering: the golden default deck, strict templates, user overrides."""

import re
from pathlib import Path

import pytest

from drumlig.render import deck
from drumlig.errors import TemplateError
from drumlig.render.scene import Geometry, Numerics, Scene, small_scene
from drumlig.render.folder import deck_texts

GOLDEN = Path(__file__).parent / "golden"


def test_default_deck_matches_the_golden_file():
    """Regenerate with ``python tests/golden/regen.py`` after a deliberate change."""
    fresh, resume = deck_texts(Scene(), created="GOLDEN")
    assert fresh == (GOLDEN / "default_deck.lmp").read_text()
    assert resume == (GOLDEN / "default_resume.lmp").read_text()


def test_deck_carries_the_derived_numbers():
    s = Scene()
    d = s.derive()
    fresh, _ = deck_texts(s)
    assert f"timestep {deck.number(d.dt)}" in fresh
    assert f"period {deck.number(d.period)}" in fresh
    assert f"kn peratomtypepair 2 {deck.number(d.particle_particle.kn)} {deck.number(d.particle_wall.kn)}" in fresh
    assert "processors 1 1 ${nprocs}" in fresh
    assert "thermo_modify lost error" in fresh
    assert f"run {d.steps_total} upto" in fresh
    # Rotation counter-clockwise about +z for the drum and plates, the pipe fixed.
    assert len(re.findall(r"move/mesh mesh (\w+) rotate origin 0. 0. 0. axis 0. 0. 1.", fresh)) == 3
    assert "move/mesh mesh pipe" not in fresh


def test_only_what_the_scene_needs():
    periodic, _ = deck_texts(small_scene(geometry=Geometry(drum_radius=0.05, drum_length=0.024, config="C0",
                                                          ratio=10 / 3, ends="periodic")))
    assert "plate0" not in periodic and "end plates" not in periodic
    assert "boundary f f p" in periodic
    plain, _ = deck_texts(small_scene())
    assert "rolling_friction" not in plain and "coefficientRollingFriction" not in plain
    rolling, _ = deck_texts(small_scene(numerics=Numerics(rolling_friction=0.05, mesh_size=0.008)))
    assert "rolling_friction cdt" in rolling and "coefficientRollingFriction" in rolling


def test_ring_dump_of_a_pipe_thinner_than_a_bead_reaches_the_axis():
    # C3 in a 10 cm drum: pipe 6.7 mm, ring dumps from Rp - 2 r_max < 0; LIGGGHTS refuses a
    # cylinder region of radius 0 ("Illegal region cylinder command", found by the stability matrix)
    thin, _ = deck_texts(small_scene(geometry=Geometry.from_config("C3", drum_radius=0.1, drum_length=0.024)))
    assert "region ring_inner" not in thin
    assert re.search(r"region ring_zone cylinder z 0\. 0\. [0-9.]+ ", thin)
    wide, _ = deck_texts(small_scene())
    assert "region ring_zone intersect 2 ring_outer ring_inner" in wide


def test_resume_deck_reads_the_restart_and_skips_the_fill():
    _, resume = deck_texts(small_scene())
    assert "read_restart ${restart_file}" in resume
    assert "all insert/pack" not in resume and "create_box" not in resume


def test_missing_value_is_a_template_error(tmp_path):
    (tmp_path / "deck.lmp.j2").write_text("{{ not_defined }}\n")
    with pytest.raises(TemplateError, match="not_defined"):
        deck_texts(small_scene(), templates=tmp_path)


def test_user_template_overrides_one_block(tmp_path):
    (tmp_path / "deck.lmp.j2").write_text(
        '{% extends "drumlig/deck.lmp.j2" %}\n{% block output %}\n# my own dumps\n{% endblock %}\n'
    )
    fresh, resume = deck_texts(small_scene(), templates=tmp_path)
    assert "# my own dumps" in fresh and "dump ring" not in fresh
    assert "dump ring" in resume  # untouched template


def test_missing_template_folder():
    with pytest.raises(TemplateError, match="does not exist"):
        deck.environment("/no/such/folder")


def test_pour_layer_bounds_each_pour_to_a_band_above_the_bed():
    from drumlig.render.scene import Fill

    whole, _ = deck_texts(Scene(fill=Fill(pour_layer=0.0)))
    assert "pour_ceiling" not in whole
    assert re.search(r"region above\$\{pour\} block \S+ \S+ \$\{pour_bottom\} 0\.22728 ", whole)
    s = Scene(fill=Fill(pour_layer=4.0, max_pours=80))
    d = s.derive()
    band, _ = deck_texts(s)
    assert d.pour_layer == pytest.approx(4 * 2 * s.particles.radius)
    assert f"variable pour_ceiling equal ${{pour_bottom}}+{deck.number(d.pour_layer)}" in band
    assert "${pour_bottom} ${pour_ceiling}" in band
    # a band falls less far than the whole drum: shorter pours
    assert d.pour_stage_steps < Scene(fill=Fill(pour_layer=0.0)).derive().pour_stage_steps


def test_count_trim_keeps_the_derived_count_and_height_trim_cuts_at_h0():
    from drumlig.render.scene import Fill

    s = Scene(fill=Fill(trim="count"))
    d = s.derive()
    count, _ = deck_texts(s)
    assert f'if "${{trim_count}} < {d.n_particles}" then "variable trim_lo equal ${{trim_mid}}"' in count
    assert "delete_atoms region above_trim" in count and "above_h0" not in count
    height, _ = deck_texts(Scene(fill=Fill(trim="height")))
    assert "delete_atoms region above_h0" in height and "trim_count" not in height
