"""Scene inputs, validation and derived numbers."""

import math

import pytest

from drumlig.errors import ConfigError
from drumlig.render.scene import CONFIGS, DT_FRACTION_LIMIT, Fill, Geometry, Motion, Numerics, Scene, bed_area, disk_area_below, omega_from_froude, small_scene


def test_froude_and_rpm_are_one_input():
    m = Motion.from_rpm(20, 0.2)
    omega = 20 * 2 * math.pi / 60
    assert m.froude == pytest.approx(0.2 * omega**2 / 9.81)
    assert omega_from_froude(m.froude, 0.2) == pytest.approx(omega)
    d = Scene(motion=m).derive()
    assert d.rpm == pytest.approx(20)
    assert d.period == pytest.approx(3.0)


def test_paper_froude_range_matches_table_1_speeds():
    # The paper quotes 2.24e-2 .. 3.57e-1 for 10 .. 40 rpm in a 0.2 m drum.
    assert Motion.from_rpm(10, 0.2).froude == pytest.approx(2.24e-2, rel=3e-3)
    assert Motion.from_rpm(40, 0.2).froude == pytest.approx(3.57e-1, rel=3e-3)


def test_configurations():
    for name, ratio in CONFIGS.items():
        g = Geometry.from_config(name)
        assert g.pipe_radius == pytest.approx(0.2 / ratio)


def test_bed_geometry():
    assert disk_area_below(1.0, 0.0) == pytest.approx(math.pi / 2)
    assert disk_area_below(1.0, 1.0) == pytest.approx(math.pi)
    assert disk_area_below(1.0, -2.0) == 0.0
    # beta = 0: half the annulus.
    assert bed_area(0.2, 0.02, 0.0) == pytest.approx(math.pi * (0.2**2 - 0.02**2) / 2)


def test_derived_numbers_of_the_default_scene():
    s = Scene()
    d = s.derive()
    assert d.h0 == pytest.approx(0.5 * 0.02)
    assert d.dt == pytest.approx(s.numerics.dt_fraction * d.tc_min)
    # The smallest beads (0.92 r) collide fastest: t_c scales nearly as sqrt(m*) ~ r^1.5
    # (not exactly: the damping rate gamman is fixed per unit mass).
    assert d.tc_min < d.particle_particle.contact_time
    assert d.tc_min == pytest.approx(d.particle_particle.contact_time * 0.92**1.5, rel=1e-3)
    assert d.steps_per_revolution == math.ceil(d.period / d.dt)
    assert d.steps_total == math.ceil(s.numerics.revolutions * d.steps_per_revolution)
    # the count trim (default) keeps exactly bed_packing x the bed volume below h0; the height
    # trim only estimates its count, at packing_guess 0.6
    estimate = 0.6 * bed_area(0.2, 0.02, 0.01) * 0.16 / s.particles.mean_volume
    assert s.fill.trim == "count"
    assert d.n_particles == round(estimate * 0.55 / 0.6) and d.pour_count_target > d.n_particles
    height = Scene(fill=Fill(trim="height")).derive()
    assert height.n_particles == pytest.approx(estimate, rel=1e-3)
    assert d.ring_outer - d.ring_inner == pytest.approx(2 * s.particles.radius)
    lo, hi = d.box[0]
    assert lo < -0.2 and hi > 0.2  # the box contains the rotating drum


def test_class_radii_span_the_spread_with_the_right_mean():
    r = Scene().particles.class_radii()
    assert r.mean() == pytest.approx(0.004)
    assert r.min() > 0.004 * 0.9 and r.max() < 0.004 * 1.1


def test_id_is_stable_and_follows_inputs():
    assert Scene().id == Scene().id
    assert Scene().id != Scene(fill=Fill(beta=0.6)).id
    assert Scene().name == "C2_fr0.134_b0.50"


def test_updated_replaces_single_fields_and_keeps_the_rest_of_each_section():
    base = small_scene()
    s = base.updated(numerics={"revolutions": 2.0}, fill={"beta": -0.5})
    assert s.numerics.revolutions == 2.0 and s.fill.beta == -0.5
    assert s.numerics.min_segments == base.numerics.min_segments == 24 and s.fill.overfill == base.fill.overfill == 1.0
    assert s.geometry == base.geometry and s.id != base.id and base.numerics.revolutions == 1.0
    with pytest.raises(ConfigError, match="'name'"):
        base.updated(name={"x": 1})
    with pytest.raises(ConfigError, match=r"\[fill\] has no field 'no_such_field'; its fields: beta, "):
        base.updated(fill={"no_such_field": 1})


def test_toml_round_trip(tmp_path):
    s = small_scene(fill=Fill(beta=-0.5))
    import tomli_w

    path = tmp_path / "scene.toml"
    path.write_text(tomli_w.dumps(s.to_dict()))
    back = Scene.from_toml(path)
    assert back == s
    assert back.id == s.id


def test_scene_file_with_rpm_and_config(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('[geometry]\nconfig = "C3"\n[motion]\nrpm = 20\n[fill]\nbeta = 1.5\n')
    s = Scene.from_toml(path)
    assert s.geometry.ratio == 15.0
    assert s.derive().rpm == pytest.approx(20)


@pytest.mark.parametrize(
    "text,match",
    [
        ("[geometry]\nbogus = 1\n", "unknown key 'bogus'"),
        ("[nonsense]\n", "unknown section"),
        ("[fill]\nbeta = 'high'\n", "fill.beta"),
        ('[geometry]\nconfig = "C7"\n', "C7"),
        ("[motion]\nrpm = 20\nfroude = 0.1\n", "either froude or rpm"),
        ("not toml ===", "not valid TOML"),
    ],
)
def test_bad_scene_files(tmp_path, text, match):
    path = tmp_path / "s.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=match):
        Scene.from_toml(path)


@pytest.mark.parametrize(
    "scene,match",
    [
        (Scene(motion=Motion(froude=0.0)), "must be > 0"),
        (Scene(motion=Motion(froude=-0.1)), "must be > 0"),
        (Scene(motion=Motion(froude=1.0)), "centrifuge"),
        (Scene(fill=Fill(beta=10.0)), "outside the drum"),
        (Scene(fill=Fill(beta=-10.0)), "outside the drum"),
        (Scene(geometry=Geometry(ratio=1.05)), "does not fit"),
        (Scene(geometry=Geometry(ratio=0.5)), "must be > 1"),
        (Scene(geometry=Geometry(drum_radius=-0.2)), "drum_radius"),
        (Scene(geometry=Geometry(ends="open")), "ends"),
        (Scene(numerics=Numerics(dt_fraction=0.5)), "stable limit"),
        (Scene(numerics=Numerics(mixing_rule="max")), "mixing_rule"),
    ],
)
def test_bad_values_name_the_value_and_the_range(scene, match):
    with pytest.raises(ConfigError, match=match):
        scene.validate()


def test_force_admits_an_unsafe_time_step_only():
    unsafe = Scene(numerics=Numerics(dt_fraction=2 * DT_FRACTION_LIMIT))
    unsafe.validate(force=True)
    with pytest.raises(ConfigError):
        Scene(motion=Motion(froude=2.0)).validate(force=True)


def test_prime_search_is_exact_and_fast_for_any_seed():
    import time

    from drumlig.render.seeds import derived_seeds, next_prime
    from drumlig.render.validate import INT32_MAX, MAX_SIZE_CLASSES, SEED_MAX

    def trial(n):
        n = max(n, 10007)
        while any(n % k == 0 for k in range(2, math.isqrt(n) + 1)):
            n += 1
        return n

    for n in (*range(0, 20000, 37), 2**31 - 100, 999_999_937, 1_000_000_008):
        assert next_prime(n) == trial(n)
    start = time.monotonic()
    assert next_prime(2**63 - 25) == 2**63 - 25  # the largest prime below 2^63
    assert time.monotonic() - start < 1
    # The largest seed root admitted leaves every derived seed inside LIGGGHTS' int32.
    assert max(derived_seeds(SEED_MAX, MAX_SIZE_CLASSES)) <= INT32_MAX
    Scene(numerics=Numerics(seed=SEED_MAX)).validate()
    with pytest.raises(ConfigError, match="seed=2147000001 must be in"):
        Scene(numerics=Numerics(seed=SEED_MAX + 1)).validate()


def test_pour_layer_is_zero_or_at_least_one_diameter():
    Scene(fill=Fill(pour_layer=0.0)).validate()
    Scene(fill=Fill(pour_layer=1.0)).validate()
    with pytest.raises(ConfigError, match="pour_layer"):
        Scene(fill=Fill(pour_layer=0.5)).validate()


def test_trim_is_count_or_height_and_bed_packing_is_physical():
    with pytest.raises(ConfigError, match="trim"):
        Scene(fill=Fill(trim="surface")).validate()
    with pytest.raises(ConfigError, match="bed_packing"):
        Scene(fill=Fill(bed_packing=0.9)).validate()


def test_a_record_from_before_a_field_existed_keeps_how_it_was_rendered():
    # a run folder rendered before fill.trim existed was height-trimmed, whatever today's default
    old = Scene(fill=Fill(trim="height")).to_dict()
    del old["fill"]["trim"]
    assert Scene.from_record(old).fill.trim == "height"
    assert Scene.from_record(old).id == Scene(fill=Fill(trim="height")).id
    # a scene file a user writes takes today's default
    assert Scene.from_dict(old).fill.trim == "count" == Scene().fill.trim
    assert Scene().id != Scene(fill=Fill(trim="height")).id
