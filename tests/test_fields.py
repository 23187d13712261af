"""RingField, RingAverage and SectionField on synthetic frames with known answers."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from drumlig.errors import AnalysisError, ConfigError, NotComputedError
from drumlig.analyse.fields.ring import RingAverage, RingField, free_fall_speed, theta_degrees
from drumlig.analyse.fields.section import SectionField

RP, W, ZR = 0.02, 0.008, (0.0, 0.16)
SCALE = free_fall_speed(0.2)

PER_REV_COLUMNS = [
    "rev", "bin", "theta_lo", "theta_hi", "theta_mid", "count", "speed", "speed_scaled",
    "v_theta", "v_rho", "packing",
]  # fmt: skip
PROFILE_COLUMNS = [
    "bin", "theta_lo", "theta_hi", "theta_mid", "speed_scaled", "speed_scaled_std", "v_theta",
    "v_theta_std", "packing", "packing_std", "count", "n_revolutions", "n_frames",
]  # fmt: skip


def ring(**kw):
    kw.setdefault("speed_scale", SCALE)
    return RingField(RP, W, ZR, **kw)


def at_angle(deg, rho=RP + W / 2, z=0.08):
    t = math.radians(deg)
    return np.array([[rho * math.cos(t), rho * math.sin(t), z]])


# ---------------------------------------------------------------------------- RingField
def test_rigid_rotation_gives_v_theta_equal_omega_rho():
    rng = np.random.default_rng(0)
    n = 200_000
    omega = 2.7
    rho = np.sqrt(rng.uniform(0.0, 0.04**2, n))  # the disc, ring and beyond
    t = rng.uniform(0, 2 * np.pi, n)
    pos = np.stack([rho * np.cos(t), rho * np.sin(t), rng.uniform(-0.02, 0.18, n)], 1)
    vel = np.stack([-omega * pos[:, 1], omega * pos[:, 0], np.zeros(n)], 1)
    rf = ring(packing=False).compute(pos, vel)

    r = np.hypot(pos[:, 0], pos[:, 1])
    in_ring = (r >= RP) & (r < RP + W) & (pos[:, 2] >= ZR[0]) & (pos[:, 2] < ZR[1])
    k = np.floor(theta_degrees(pos[:, 0], pos[:, 1]) / 18).astype(int)
    rho_mean = np.array([r[in_ring & (k == b)].mean() for b in range(20)])
    assert rf.count.sum() == in_ring.sum()
    assert np.all(rf.count > 100)
    np.testing.assert_allclose(rf.v_theta, omega * rho_mean, rtol=1e-12)
    np.testing.assert_allclose(rf.speed, np.abs(rf.v_theta), rtol=1e-12)
    np.testing.assert_allclose(rf.v_rho, 0.0, atol=1e-12 * omega * RP)
    np.testing.assert_allclose(rf.speed_scaled, rf.speed / SCALE, rtol=1e-15)
    # clockwise rotation flips the sign of v_theta only
    rf2 = ring(packing=False).compute(pos, -vel)
    np.testing.assert_allclose(rf2.v_theta, -omega * rho_mean, rtol=1e-12)
    np.testing.assert_allclose(rf2.speed, rf.speed, rtol=1e-12)


def test_radial_velocity_sign():
    pos = np.vstack([at_angle(30), at_angle(200)])
    unit = pos[:, :2] / np.hypot(pos[:, 0], pos[:, 1])[:, None]
    vel = np.column_stack([0.5 * unit, np.zeros(2)])  # outward at 0.5 m/s
    rf = ring(packing=False).compute(pos, vel)
    assert rf.v_rho[1] == pytest.approx(0.5)
    assert rf.v_rho[11] == pytest.approx(0.5)
    assert rf.v_theta[1] == pytest.approx(0.0, abs=1e-15)


@pytest.mark.parametrize(
    "deg, expected",
    [(0.0, 0), (17.9, 0), (18.0, 1), (90.0, 5), (180.0, 10), (270.0, 15), (300.0, 16), (359.9, 19)],
)
def test_particle_at_known_angle_lands_in_its_bin(deg, expected):
    pos = at_angle(deg)
    if deg >= 180.0 + 1e-9:
        assert pos[0, 1] < 0  # the lower half: negative y
    rf = ring(packing=False).compute(pos, np.zeros((1, 3)))
    assert rf.count.tolist() == [1 if b == expected else 0 for b in range(20)]


def test_angle_convention_and_edges():
    # just below +x: bin 19; within float noise of 360 (and -0.0): bin 0, never a bin 20
    rf = ring(packing=False)
    assert rf.angular_bin(np.array([1.0]), np.array([-1e-6])).tolist() == [19]
    assert rf.angular_bin(np.array([1.0, 1.0, 1.0]), np.array([-1e-12, -1e-300, -0.0])).tolist() == [
        0,
        0,
        0,
    ]
    assert theta_degrees(0.0, -1.0) == pytest.approx(270.0)
    assert theta_degrees(-1.0, 0.0) == pytest.approx(180.0)
    # just below an edge by float noise goes to the upper bin; by a real amount stays below
    t = np.radians([36.0 - 1e-12, 36.0 - 1e-6])
    assert rf.angular_bin(np.cos(t), np.sin(t)).tolist() == [2, 1]
    assert rf.theta_lo[1] == 18.0 and rf.theta_hi[19] == 360.0 and rf.theta_mid[0] == 9.0


def test_ring_membership_radial_and_axial_limits():
    pts = np.vstack(
        [
            at_angle(45, rho=RP),  # on the pipe surface: in
            at_angle(45, rho=RP - 1e-6),  # inside the pipe: out
            at_angle(45, rho=RP + W),  # outer edge: out (half-open)
            at_angle(45, rho=RP + W - 1e-9),  # in
            at_angle(45, z=ZR[0]),  # in
            at_angle(45, z=ZR[1]),  # out
            at_angle(45, z=-0.001),  # out
        ]
    )
    rf = ring(packing=False).compute(pts, np.zeros_like(pts))
    assert rf.count[2] == 3
    assert rf.count.sum() == 3


def test_empty_bins_are_nan_and_packing_zero():
    pos = at_angle(100)
    rf = ring().compute(pos, np.array([[0.0, 1.0, 0.0]]), [0.004])
    assert rf.count[5] == 1
    assert np.isnan(rf.speed[0]) and np.isnan(rf.v_theta[0]) and np.isnan(rf.v_rho[0])
    assert rf.packing[15] == 0.0
    assert rf.packing[5] > 0


def test_ring_packing_of_spheres_inside_bins():
    """Spheres wholly inside one bin: packing = n V / bin volume (within the voxel error)."""
    r = 0.0015
    pos = np.vstack([at_angle(9.0, z=z) for z in (0.02, 0.05, 0.09, 0.13)])  # bin 0
    rf = ring(voxel_size=r / 10).compute(pos, np.zeros_like(pos), r)
    expected = 4 * (4 / 3 * math.pi * r**3) / rf.bin_volume[0]
    assert rf.packing[0] == pytest.approx(expected, rel=5e-3)
    assert np.all(rf.packing[1:] == 0)
    assert rf.params["voxel_size"] == pytest.approx(r / 10)


def test_periodic_slab_counts_a_sphere_cut_by_the_box_end_at_the_other_end():
    """A sphere straddling z = 0 of a periodic box: half of it is cut off at z = 0 and comes back
    through z = L; without the images only the half inside is counted."""
    r = 0.0015
    pos = at_angle(9.0, z=0.0004)  # its centre just inside, 0.4 mm from the end
    full = 4 / 3 * math.pi * r**3
    periodic = ring(voxel_size=r / 10, periodic_z=ZR).compute(pos, np.zeros_like(pos), r)
    closed = ring(voxel_size=r / 10).compute(pos, np.zeros_like(pos), r)
    assert periodic.solid_volume.sum() == pytest.approx(full, rel=5e-3)
    h = r - 0.0004  # the cap beyond z = 0
    cap = math.pi * h**2 * (3 * r - h) / 3
    assert closed.solid_volume.sum() == pytest.approx(full - cap, rel=5e-3)
    assert periodic.count.sum() == closed.count.sum() == 1  # velocities see the centre once
    assert periodic.params["periodic_z"] == ZR


def test_ring_results_before_compute_raise():
    rf = ring()
    with pytest.raises(NotComputedError):
        rf.speed
    with pytest.raises(AttributeError):  # NotComputedError is an AttributeError
        rf.packing
    assert not hasattr(rf, "count")
    rf_np = ring(packing=False).compute(at_angle(10), np.zeros((1, 3)))
    with pytest.raises(NotComputedError):
        rf_np.packing
    assert rf_np.to_dataframe()["packing"].isna().all()


def test_ring_config_errors():
    with pytest.raises(ConfigError):
        RingField(0.0, W, ZR, speed_scale=1.0)
    with pytest.raises(ConfigError):
        RingField(RP, W, (0.1, 0.1), speed_scale=1.0)
    with pytest.raises(ConfigError):
        RingField(RP, W, ZR, n_bins=0, speed_scale=1.0)
    with pytest.raises(ConfigError):
        RingField(RP, W, ZR, voxel_size=-1.0, speed_scale=1.0)
    with pytest.raises(ConfigError):
        RingField(RP, W, ZR, speed_scale=0.0)
    with pytest.raises(TypeError):
        RingField(RP, W, ZR)  # speed_scale is required
    with pytest.raises(AnalysisError):
        ring().compute(at_angle(10), np.zeros((1, 3)))  # packing needs radii
    with pytest.raises(AnalysisError):
        ring(packing=False).compute(at_angle(10), np.zeros((2, 3)))


def test_ring_to_dataframe_and_frame_duck_typing():
    class FakeFrame:
        def __init__(self, pos, vel, rad):
            self.columns = {"x": pos[:, 0], "radius": rad}
            self._p, self._v = pos, vel

        def __getitem__(self, name):
            return self.columns[name]

        def xyz(self):
            return self._p

        def velocity(self):
            return self._v

    pos = np.vstack([at_angle(10), at_angle(100)])
    vel = np.array([[0.0, 0.2, 0.0], [0.3, 0.0, 0.4]])
    rad = np.array([0.003, 0.003])
    a = ring().compute(pos, vel, rad).to_dataframe()
    b = ring().compute_frame(FakeFrame(pos, vel, rad)).to_dataframe()
    pd.testing.assert_frame_equal(a, b)
    assert list(a.columns) == [
        "bin", "theta_lo", "theta_hi", "theta_mid", "count", "speed", "speed_scaled",
        "v_theta", "v_rho", "packing",
    ]  # fmt: skip
    assert a.loc[5, "speed"] == pytest.approx(0.5)
    assert len(a) == 20


# ---------------------------------------------------------------------------- RingAverage
def _frame(n, speed, sign, deg=63.0):
    """n particles in bin 3 moving tangentially (sign +1 counter-clockwise) at `speed`."""
    pos = np.vstack([at_angle(deg, z=0.01 + 0.03 * i) for i in range(n)])
    t = math.radians(deg)
    tang = np.array([-math.sin(t), math.cos(t), 0.0])
    vel = np.tile(sign * speed * tang, (n, 1))
    return pos, vel, np.full(n, 0.002)


def test_ring_average_two_revolutions_mean_and_std():
    omega = 2 * math.pi  # period 1 s
    avg = RingAverage(ring(), omega=omega, t_start=0.5)
    assert avg.period == pytest.approx(1.0)
    frames = [
        (0.2, *_frame(4, 50.0, +1)),  # before t_start: ignored
        (0.5, *_frame(1, 1.0, +1)),  # rev 0
        (1.2, *_frame(3, 2.0, +1)),  # rev 0
        (1.5, *_frame(2, 3.0, -1)),  # rev 1 (on the boundary)
        (2.4, *_frame(2, 3.0, -1)),  # rev 1
    ]
    avg.run(frames)
    prof = avg.profile
    per = avg.per_revolution
    assert list(prof.columns[: len(PROFILE_COLUMNS)]) == PROFILE_COLUMNS
    assert list(per.columns[: len(PER_REV_COLUMNS)]) == PER_REV_COLUMNS
    assert avg.n_ignored == 1
    assert prof["n_frames"].iloc[0] == 4
    assert prof["n_revolutions"].iloc[0] == 2
    assert sorted(per["rev"].unique()) == [0, 1]

    # rev 0 is count-weighted: (1 * 1 + 3 * 2) / 4 = 1.75; rev 1: 3
    r0 = per[(per.rev == 0) & (per.bin == 3)].iloc[0]
    r1 = per[(per.rev == 1) & (per.bin == 3)].iloc[0]
    assert r0["speed"] == pytest.approx(1.75)
    assert r1["speed"] == pytest.approx(3.0)
    assert r0["v_theta"] == pytest.approx(1.75) and r1["v_theta"] == pytest.approx(-3.0)
    assert r0["count"] == pytest.approx(2.0) and r1["count"] == pytest.approx(2.0)
    assert r0["n_frames"] == 2

    b3 = prof.loc[3]
    assert b3["speed_scaled"] == pytest.approx((1.75 + 3.0) / 2 / SCALE)
    assert b3["speed_scaled_std"] == pytest.approx(abs(3.0 - 1.75) / math.sqrt(2) / SCALE)
    assert b3["v_theta"] == pytest.approx((1.75 - 3.0) / 2)
    assert b3["v_theta_std"] == pytest.approx(4.75 / math.sqrt(2))
    assert b3["count"] == pytest.approx(2.0)

    # packing: the mean over each revolution's frames, then mean and std over revolutions
    pk = [ring().compute(*f[1:]).packing[3] for f in frames[1:]]
    rev_pk = [(pk[0] + pk[1]) / 2, (pk[2] + pk[3]) / 2]
    assert b3["packing"] == pytest.approx(np.mean(rev_pk), rel=1e-12)
    assert b3["packing_std"] == pytest.approx(np.std(rev_pk, ddof=1), rel=1e-12)
    assert r0["packing"] == pytest.approx(rev_pk[0], rel=1e-12)
    # bins never visited: NaN speed, zero packing
    assert np.isnan(prof.loc[10, "speed_scaled"]) and prof.loc[10, "packing"] == 0.0
    assert prof.loc[10, "count"] == 0.0


def test_ring_average_lifecycle_and_errors():
    avg = RingAverage(ring(packing=False), omega=2.0, t_start=10.0)
    with pytest.raises(NotComputedError):
        avg.profile
    avg.prepare()
    avg.accumulate(1.0, *_frame(1, 1.0, 1)[:2])
    with pytest.raises(AnalysisError):
        avg.conclude()  # every frame was before t_start
    avg.accumulate(10.0 + 3.5 * math.pi, *_frame(1, 1.0, 1)[:2])  # 3.5 periods: rev 3
    avg.conclude()
    assert avg.per_revolution["rev"].unique().tolist() == [3]
    assert avg.n_revolutions == 1
    assert np.isnan(avg.profile.loc[3, "speed_scaled_std"])  # one revolution: no spread
    assert avg.params["period"] == pytest.approx(math.pi)
    assert avg.params["n_bins"] == 20
    assert avg.revolution_of(10.0 + math.pi * (1 - 1e-12)) == 1  # float noise at the boundary
    assert avg.revolution_of(10.0 - 1e-3) is None
    with pytest.raises(ConfigError):
        RingAverage(ring(), omega=0.0, t_start=0.0)


# ---------------------------------------------------------------------------- SectionField
def _disc_points(n, rng, rd=0.2, length=0.04):
    rho = rd * np.sqrt(rng.random(n))
    t = rng.uniform(0, 2 * np.pi, n)
    return np.stack([rho * np.cos(t), rho * np.sin(t), rng.uniform(0, length, n)], 1)


def test_section_rigid_rotation_map():
    rng = np.random.default_rng(1)
    omega, cell = 3.0, 0.02
    pos = _disc_points(400_000, rng)
    vel = np.stack([-omega * pos[:, 1], omega * pos[:, 0], np.zeros(len(pos))], 1)
    sec = SectionField(0.2, cell, (0.0, 0.04))
    sec.prepare()
    half = len(pos) // 2
    sec.accumulate(0.0, pos[:half], vel[:half], 0.001)
    sec.accumulate(0.1, pos[half:], vel[half:], 0.001)
    sec.conclude()
    assert sec.n_frames == 2
    X, Y = np.meshgrid(sec.centres, sec.centres, indexing="ij")
    corner = np.hypot(np.abs(X) + cell / 2, np.abs(Y) + cell / 2)
    full = corner < 0.2  # cells wholly inside the drum (a cut cell's mean is off its centre)
    assert full.sum() > 250 and np.all(sec.count[full] > 100)
    # within the cell-averaging error (|mean y - y_c| < cell / 2, ~ cell / 40 with 200 samples)
    assert np.max(np.abs(sec.vx[full] + omega * Y[full])) < 0.1 * omega * cell
    assert np.max(np.abs(sec.vy[full] - omega * X[full])) < 0.1 * omega * cell
    # exactly the mean over the particles of a cell
    i, j = 12, 4
    e = sec.edges
    m = (pos[:, 0] >= e[i]) & (pos[:, 0] < e[i + 1]) & (pos[:, 1] >= e[j]) & (pos[:, 1] < e[j + 1])
    assert sec.vx[i, j] == pytest.approx(-omega * pos[m, 1].mean(), rel=1e-12)
    assert sec.speed[i, j] == pytest.approx(omega * np.hypot(pos[m, 0], pos[m, 1]).mean(), rel=1e-12)
    assert sec.count[i, j] == pytest.approx(m.sum() / 2)
    df = sec.to_dataframe()
    assert list(df.columns) == ["x", "y", "vx", "vy", "speed", "count", "solid_fraction"]
    assert len(df) == sec.n_cells**2
    row = df[(df.x == X[i, j]) & (df.y == Y[i, j])].iloc[0]
    assert row["vx"] == sec.vx[i, j]


def _tilted_bed(angle_deg, rng, rd=0.2, rp=0.03, r=0.002, length=0.02, y0=0.01):
    """Simple-cubic bed (spacing 2r, random offset) below y = tan(angle) x + y0, in the drum."""
    s = 2 * r
    g = np.arange(-rd, rd, s)
    gz = np.arange(r, length - r + 1e-12, s)
    X, Y, Z = np.meshgrid(g, g, gz, indexing="ij")
    p = np.stack([X.ravel(), Y.ravel(), Z.ravel()], 1)
    p[:, :2] += rng.uniform(0, s, 2)
    rho = np.hypot(p[:, 0], p[:, 1])
    keep = (p[:, 1] < math.tan(math.radians(angle_deg)) * p[:, 0] + y0) & (rho < rd - r)
    keep &= rho > rp + r
    return p[keep]


@pytest.mark.parametrize("angle", [30.0, -30.0])
@pytest.mark.parametrize("solid", ["column", "voxel"])
def test_angle_of_repose_of_planar_tilted_bed(angle, solid):
    rng = np.random.default_rng(8)
    # cells of 3 x 3 lattice columns: interior cells hold the bulk packing exactly
    sec = SectionField(0.2, 0.012, (0.0, 0.02), solid=solid)
    sec.prepare()
    for _ in range(3 if solid == "column" else 1):
        p = _tilted_bed(angle, rng)
        sec.accumulate(None, p, np.zeros_like(p), 0.002)
    sec.conclude()
    fit = sec.angle_of_repose(pipe_radius=0.03)
    assert fit.angle == pytest.approx(angle, abs=1.0)
    assert fit.bulk == pytest.approx(math.pi / 6, rel=0.05)  # simple cubic packing
    assert fit.residual < 0.002
    assert fit.n_columns >= 12  # 14 columns of 12 mm in |x| < 0.12 m outside the pipe
    assert np.all(np.abs(fit.x) >= 0.03)  # the pipe's shadow is left out
    assert np.all(np.abs(fit.x) < 0.6 * 0.2)


def test_angle_of_repose_leaves_out_the_columns_where_the_bed_reaches_the_wall():
    rng = np.random.default_rng(8)
    # a bed filled far above the axis: on the lifted side it rises against the wall from x ~ 0.06 m
    sec = SectionField(0.2, 0.012, (0.0, 0.02))
    sec.prepare()
    for _ in range(3):
        p = _tilted_bed(30.0, rng, y0=0.14)
        sec.accumulate(None, p, np.zeros_like(p), 0.002)
    sec.conclude()
    fit = sec.angle_of_repose(pipe_radius=0.03)
    assert fit.angle == pytest.approx(30.0, abs=1.0) and fit.wall_columns >= 3
    assert np.all(np.sqrt(0.2**2 - fit.x**2) - fit.y_surface >= 0.012)
    # read through the wall, the line flattens: the bias the clearance removes
    through = sec.angle_of_repose(pipe_radius=0.03, wall_clearance=0.0)
    assert through.wall_columns == 0 and through.n_columns == fit.n_columns + fit.wall_columns
    both = sorted(zip(np.r_[fit.x, fit.x_wall], np.r_[fit.y_surface, fit.y_wall]))
    assert np.allclose(both, sorted(zip(through.x, through.y_surface)))  # the left-out heights are kept
    assert through.angle < fit.angle - 4.0 and through.residual > 10 * fit.residual
    with pytest.raises(ConfigError, match="wall_clearance"):
        sec.angle_of_repose(wall_clearance=-1.0)


def test_section_solid_fraction_column_method_conserves_volume():
    rng = np.random.default_rng(3)
    p = _tilted_bed(0.0, rng)
    sec = SectionField(0.2, 0.01, (0.0, 0.02)).compute(p, np.zeros_like(p), 0.002)
    solid = sec.solid_fraction.sum() * sec.cell_volume
    assert solid == pytest.approx(len(p) * 4 / 3 * math.pi * 0.002**3, rel=1e-12)
    vox = SectionField(0.2, 0.01, (0.0, 0.02), solid="voxel").compute(p, np.zeros_like(p), 0.002)
    assert vox.solid_fraction.sum() == pytest.approx(sec.solid_fraction.sum(), rel=1e-2)
    assert vox.params["voxel_size"] == pytest.approx(0.0004)


def test_section_lifecycle_and_errors():
    sec = SectionField(0.2, 0.01, (0.0, 0.02), t_start=1.0)
    with pytest.raises(NotComputedError):
        sec.vx
    sec.prepare()
    sec.accumulate(0.5, np.zeros((1, 3)) + 0.001, np.zeros((1, 3)), 0.001)
    assert sec.n_ignored == 1
    with pytest.raises(AnalysisError):
        sec.conclude()
    with pytest.raises(ConfigError):
        SectionField(0.2, 0.0, (0.0, 0.02))
    with pytest.raises(ConfigError):
        SectionField(0.2, 0.01, (0.0, 0.02), solid="magic")
    empty = SectionField(0.2, 0.01, (0.0, 0.02)).compute(np.zeros((0, 3)), np.zeros((0, 3)), [])
    with pytest.raises(AnalysisError):
        empty.angle_of_repose()


def test_ring_average_packing_every_uses_only_those_frames():
    """With packing_every=2 the packing of a revolution is the mean over frames 0, 2, 4, ...;
    velocities still use every frame."""
    rf = RingField(0.02, 0.008, (0.0, 0.04), voxel_size=0.0016, speed_scale=1.0)
    rng = np.random.default_rng(7)
    frames = []
    for k in range(4):  # a different number of beads in each frame: packing differs per frame
        n = 20 + 30 * k
        theta = rng.uniform(0, 2 * np.pi, n)
        rho = rng.uniform(0.024, 0.025, n)
        pos = np.column_stack([rho * np.cos(theta), rho * np.sin(theta), rng.uniform(0.01, 0.03, n)])
        frames.append((float(k), pos, np.zeros((n, 3)) + [0.0, 0.0, 0.1 * (k + 1)], np.full(n, 0.001)))
    every = RingAverage(rf, omega=2 * np.pi / 10.0, t_start=0.0, packing_every=2).run(frames)
    packings = [RingField(0.02, 0.008, (0.0, 0.04), voxel_size=0.0016, speed_scale=1.0).compute(p, v, r).packing
                for _, p, v, r in frames]
    np.testing.assert_allclose(every.per_revolution["packing"], (packings[0] + packings[2]) / 2, rtol=1e-12)
    assert not np.allclose((packings[0] + packings[2]) / 2, np.mean(packings, axis=0))
    all_frames = RingAverage(rf, omega=2 * np.pi / 10.0, t_start=0.0).run(frames)
    np.testing.assert_allclose(every.per_revolution["speed"], all_frames.per_revolution["speed"])
    with pytest.raises(ConfigError, match="packing_every"):
        RingAverage(rf, omega=1.0, t_start=0.0, packing_every=0)


def test_packing_registry_names_every_method_once():
    from drumlig.analyse.fields import packing

    assert packing.registered_packing_methods() == packing.PACKING_METHODS  # the ring imported them all
    assert packing.packing_method("polar").fallback == "chords"
    assert all(packing.packing_method(m).fallback is None for m in ("chords", "voxels"))
    with pytest.raises(ConfigError, match="packing_method must be one of polar, chords, voxels"):
        packing.packing_method("cubes")
    with pytest.raises(ConfigError, match="not one of"):
        packing.register_packing("cubes", lambda *a: None)
    with pytest.raises(ConfigError, match="registered already"):
        packing.register_packing("polar", lambda *a: None)


def test_packing_names_import_without_numpy():
    import subprocess
    import sys

    code = "import sys, drumlig.analyse.fields.packing; print('numpy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_angle_of_repose_leaves_out_the_columns_a_thin_bed_only_covers():
    rng = np.random.default_rng(9)
    # a bed barely above the drum's bottom: on the lower side its surface runs into the lower wall
    sec = SectionField(0.2, 0.012, (0.0, 0.02))
    sec.prepare()
    for _ in range(3):
        p = _tilted_bed(30.0, rng, y0=-0.15, rp=0.0)
        sec.accumulate(None, p, np.zeros_like(p), 0.002)
    sec.conclude()
    fit = sec.angle_of_repose(x_fraction=1.0)
    assert fit.wall_columns >= 1 and np.all(fit.x_wall < 0)  # the lower end
    assert np.all(fit.y_surface + np.sqrt(0.2**2 - fit.x**2) >= 0.012)
    assert fit.angle == pytest.approx(30.0, abs=1.5)
