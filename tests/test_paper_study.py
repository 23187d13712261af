"""bench/paper_study.py (the paper's study: grid, stages, claims, figures) on synthetic summaries.

No engine: every input is a summary table (and ring profiles) built here, with a known answer."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from drumlig.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("paper_study", ROOT / "bench" / "paper_study.py")
ps = importlib.util.module_from_spec(_spec)
sys.modules["paper_study"] = ps
_spec.loader.exec_module(ps)


def row(config="C2", rpm=20.0, beta=0.5, regime="BF", uncertain=False, seed=10007, run=None, **zones):
    r = {"run": run or f"{config}_rpm{rpm:g}_b{beta:.2f}" + (f"_s{seed}" if seed != 10007 else ""),
         "froude": ps.froude(rpm), "rpm": rpm, "beta": beta, "ratio": ps.CONFIGS[config], "config": config,
         "regime": regime, "status": "analysed", "uncertain": uncertain, "seed": seed,
         "zone1_peak": 0.3, "zone1_peak_std": 0.005, "zone2_peak": 0.2, "zone2_peak_std": 0.005,
         "zone3_extent": 90.0, "zone1_angle": 135.0, "zone2_angle": 315.0}
    r.update(zones)
    return r


def study_of(rows, tmp_path, profiles=None, name="summary.csv"):
    path = tmp_path / name
    pd.DataFrame(rows).to_csv(path, index=False)
    if profiles is not None:
        profiles.to_csv(path.with_name("profiles.csv"), index=False)
    return ps.load_study(path)


def verdict(study, key):
    return {c.key: c for c in ps.claims(study)}[key]


def fr_rows(z1, z2, betas=(0.0, 0.5, 1.0)):
    """Biflow rows at four speeds; z1(rpm), z2(rpm) give the zone peaks (plus a little noise)."""
    rng = np.random.default_rng(3)
    out = []
    for b in betas:
        for rpm in ps.RPMS:
            out.append(row(rpm=rpm, beta=b, zone1_peak=z1(rpm) + rng.normal(0, 0.002),
                           zone2_peak=z2(rpm) + rng.normal(0, 0.002)))
    return out


# ------------------------------------------------------------------------------ verdicts


def test_rising_zone2_trend_holds_and_flat_zone1_holds(tmp_path):
    s = study_of(fr_rows(lambda r: 0.30, lambda r: 0.10 + 0.004 * r), tmp_path)
    assert verdict(s, "z2_fr").verdict == "holds"
    assert "rises" in verdict(s, "z2_fr").measured
    assert verdict(s, "z1_fr").verdict == "holds"  # no clear trend, as the paper says
    assert verdict(s, "z2_moving").verdict == "holds"
    still = study_of(fr_rows(lambda r: 0.30, lambda r: 0.0), tmp_path, name="still.csv")
    assert verdict(still, "z2_moving").verdict == "does not hold"
    assert verdict(still, "curvy_fr").verdict == "cannot tell (12 runs; no outline_rms_far)"
    assert verdict(still, "central_beta").verdict == "cannot tell (12 runs; no material_area)"


def test_flat_zone2_does_not_hold_and_rising_zone1_breaks_no_trend(tmp_path):
    s = study_of(fr_rows(lambda r: 0.10 + 0.004 * r, lambda r: 0.20), tmp_path)
    assert verdict(s, "z2_fr").verdict == "does not hold"
    assert "flat" in verdict(s, "z2_fr").measured
    assert verdict(s, "z1_fr").verdict == "does not hold"


def test_falling_zone2_does_not_hold(tmp_path):
    s = study_of(fr_rows(lambda r: 0.3, lambda r: 0.30 - 0.004 * r), tmp_path)
    c = verdict(s, "z2_fr")
    assert c.verdict == "does not hold" and "falls" in c.measured


def test_too_few_speeds_cannot_tell_with_the_run_count(tmp_path):
    rows = [row(rpm=rpm, beta=b) for rpm in (10.0, 20.0) for b in (0.0, 0.5)]
    c = verdict(study_of(rows, tmp_path), "z2_fr")
    assert c.verdict == "cannot tell (4 runs; need 3 values of Fr in one series)"


def test_noise_larger_than_the_trend_is_flat(tmp_path):
    rng = np.random.default_rng(0)
    rows = [row(rpm=rpm, beta=0.5, zone2_peak=0.2 + 0.0001 * rpm + rng.normal(0, 0.05)) for rpm in ps.RPMS]
    c = verdict(study_of(rows, tmp_path), "z2_fr")
    assert c.verdict == "does not hold" and "flat" in c.measured


def test_beta_trends_follow_the_data(tmp_path):
    betas = (-0.5, 0.0, 0.5, 1.0, 1.5)
    good = [row(beta=b, zone1_peak=0.2 + 0.05 * b, zone2_peak=0.3 - 0.04 * b, zone3_extent=150 - 30 * b)
            for b in betas]
    s = study_of(good, tmp_path)
    assert [verdict(s, k).verdict for k in ("z1_beta", "z2_beta", "z3_beta")] == ["holds"] * 3
    bad = [row(beta=b, zone1_peak=0.2 - 0.05 * b, zone2_peak=0.3 + 0.04 * b, zone3_extent=150 + 30 * b)
           for b in betas]
    s = study_of(bad, tmp_path, name="bad.csv")
    assert [verdict(s, k).verdict for k in ("z1_beta", "z2_beta", "z3_beta")] == ["does not hold"] * 3


def test_regime_claims(tmp_path):
    col = {-1.0: "MD", -0.5: "BF", 0.0: "BF", 0.5: "BF", 1.0: "BF", 1.5: "MU", 2.0: "MU"}
    rows = [row(config="C1", beta=b, regime=r, zone3_extent=0.0 if r == "MU" else 200.0 if r == "MD" else 100.0)
            for b, r in col.items()]
    # the smaller pipe reaches MU later: its BF/MU boundary is higher
    rows += [row(config="C2", beta=b, regime="MU" if b >= 2 else "BF", zone3_extent=0.0 if b >= 2 else 100.0)
             for b in col]
    s = study_of(rows, tmp_path)
    assert verdict(s, "mu_above_1").verdict == "does not hold"  # C2 at 1.5 is BF
    assert verdict(s, "order").verdict == "holds"
    assert verdict(s, "bf_lower_for_bigger_pipe").verdict == "holds"
    assert verdict(s, "mu_no_depletion").verdict == "holds"
    assert verdict(s, "md_depleted").verdict == "holds"
    # the other way round: the bigger pipe keeps BF higher
    rows2 = [dict(r, regime="MU" if r["beta"] >= 2 else r["regime"]) if r["config"] == "C1" else
             dict(r, regime="MU" if r["beta"] >= 1.5 else "BF") for r in rows]
    s2 = study_of(rows2, tmp_path, name="s2.csv")
    assert verdict(s2, "bf_lower_for_bigger_pipe").verdict == "does not hold"
    # an out-of-order column breaks the ordering
    rows3 = rows + [row(config="C0", beta=b, regime=r) for b, r in ((-1.0, "BF"), (0.0, "MD"), (1.0, "MU"))]
    assert verdict(study_of(rows3, tmp_path, name="s3.csv"), "order").verdict == "does not hold"
    # all Biflow at beta 0..1 says nothing of MD below; all Biflow down to beta -1 says it is missing
    upper = [row(config="C2", rpm=rpm, beta=b, regime="BF") for rpm in (10.0, 20.0) for b in (0.0, 0.5, 1.0)]
    assert verdict(study_of(upper, tmp_path, name="s4.csv"), "order").verdict.startswith("cannot tell")
    down = upper + [row(config="C2", rpm=10.0, beta=b, regime="BF") for b in (-1.0, -0.5)]
    assert verdict(study_of(down, tmp_path, name="s5.csv"), "order").verdict == "does not hold"


def test_uncertain_calls_do_not_decide_regime_claims(tmp_path):
    rows = [row(beta=b, regime="BF", uncertain=True) for b in (1.5, 2.0)]
    c = verdict(study_of(rows, tmp_path), "mu_above_1")
    assert c.verdict.startswith("cannot tell")


def test_seed_spread_enters_the_error_bar(tmp_path):
    rows = [row(beta=0.5, zone1_peak=0.30), row(beta=0.5, zone1_peak=0.36, seed=20011)]
    pts = ps.points(study_of(rows, tmp_path))
    assert len(pts) == 1 and pts["n_seeds"].iloc[0] == 2
    assert pts["zone1_peak"].iloc[0] == pytest.approx(0.33)
    assert pts["zone1_peak_err"].iloc[0] == pytest.approx(math.sqrt(0.005**2 + np.std([0.30, 0.36], ddof=1) ** 2))


def test_pooled_trend_recovers_a_known_slope():
    df = pd.DataFrame({"x": [0, 1, 2, 3] * 2, "g": [0] * 4 + [1] * 4,
                       "y": [1.0, 1.5, 2.0, 2.5, 5.0, 5.5, 6.0, 6.5]})
    t = ps.pooled_trend(df.assign(y=df["y"] + [0.01, -0.01, 0.01, -0.01] * 2), "x", "y", None, ["g"])
    assert t.slope == pytest.approx(0.5, abs=0.01) and t.call == "rises"
    assert ps.pooled_trend(df[df["x"] < 2], "x", "y", None, ["g"]) is None  # two x values: cannot tell


# ------------------------------------------------------------------------------ stages


def test_extension_rule():
    rows = []
    rows += [row(config="C1", rpm=10.0, beta=b, regime="MU" if b >= 2 else "BF") for b in ps.BETAS]  # MU: none
    rows += [row(config="C2", rpm=10.0, beta=b, regime="BF") for b in ps.BETAS]  # no MU: 3, 4
    rows += [row(config="C0", rpm=10.0, beta=b, regime="BF") for b in ps.BETAS]  # no MU: 3 only (4 leaves the drum)
    rows += [row(config="C3", rpm=10.0, beta=b, regime="MU" if b == 2 else "BF", uncertain=b == 2)
             for b in ps.BETAS]  # only an uncertain MU: extend
    rows += [row(config="C2", rpm=20.0, beta=b, regime="BF") for b in ps.BETAS[:-1]]  # beta 2 missing: pending
    tables, lines = ps.extension(pd.DataFrame(rows))
    got = sorted((t["geometry"]["config"], t["motion"]["rpm"], t["fill"]["beta"]) for t in tables)
    assert got == [("C0", 10.0, 3.0), ("C2", 10.0, 3.0), ("C2", 10.0, 4.0), ("C3", 10.0, 3.0), ("C3", 10.0, 4.0)]
    text = "\n".join(lines)
    assert "C1 10 rpm: MU at beta 2: no extension" in text
    assert "C2 20 rpm: pending (1 of 7" in text
    assert "C0 10 rpm" in text and "beta 4 leaves the drum" in text
    # once stage 2 is there, it is not planned again
    done = rows + [row(config="C2", rpm=10.0, beta=b) for b in (3.0, 4.0)]
    assert ("C2", 10.0, 3.0) not in {(t["geometry"]["config"], t["motion"]["rpm"], t["fill"]["beta"])
                                     for t in ps.extension(pd.DataFrame(done))[0]}
    assert ("C2 10 rpm: no MU by beta 2; stage 2 run (beta 3 BF, beta 4 BF): the column is Biflow up to the "
            "grid's last fill (bracket steps past it)") in ps.extension(pd.DataFrame(done))[1]
    # a certain MU at beta 3 brackets the boundary: beta 4 is not asked for
    tables, lines = ps.extension(pd.DataFrame(rows + [row(config="C3", rpm=10.0, beta=3.0, regime="MU")]))
    assert ("C3", 10.0, 4.0) not in {(t["geometry"]["config"], t["motion"]["rpm"], t["fill"]["beta"]) for t in tables}
    assert "C3 10 rpm: only uncertain MU by beta 2; MU at beta 3 (stage 2): no further extension" in lines
    # an uncertain stage-2 MU and a BF above it: the calls are listed, not called a Biflow column
    more = rows + [row(config="C2", rpm=10.0, beta=3.0, regime="MU", uncertain=True), row(config="C2", rpm=10.0, beta=4.0)]
    line = next(l for l in ps.extension(pd.DataFrame(more))[1] if l.startswith("C2 10 rpm"))
    assert "beta 3 MU (uncertain), beta 4 BF" in line and "Biflow up to" not in line
    # a stage-2 point that failed (no call) is planned again
    failed = rows + [row(config="C2", rpm=10.0, beta=3.0), dict(row(config="C2", rpm=10.0, beta=4.0), status="failed",
                                                                 regime=None)]
    assert ("C2", 10.0, 4.0) in {(t["geometry"]["config"], t["motion"]["rpm"], t["fill"]["beta"])
                                 for t in ps.extension(pd.DataFrame(failed))[0]}


def _planned(tables):
    return sorted((t["geometry"]["config"], t["motion"]["rpm"], t["fill"]["beta"]) for t in tables)


def test_bracketing_steps_outward_until_the_end_regime():
    stage1 = [row(config="C2", rpm=30.0, beta=b) for b in ps.BETAS]
    # Biflow through stage 2: one step up (beta 5) and one down (beta -1.5)
    tables, lines = ps.bracketing(pd.DataFrame(stage1 + [row(config="C2", rpm=30.0, beta=b) for b in (3.0, 4.0)]))
    assert _planned(tables) == [("C2", 30.0, -1.5), ("C2", 30.0, 5.0)]
    assert "C2 30 rpm above: MU not reached by beta 4 (BF): run beta 5" in lines
    # stage 2 not run yet: the upper side waits for it, the lower one does not
    tables, lines = ps.bracketing(pd.DataFrame(stage1))
    assert _planned(tables) == [("C2", 30.0, -1.5)] and "C2 30 rpm above: stage 2 first (extend)" in lines
    # both ends reached (a certain MU at 5, a certain MD at -2): nothing more
    ends = stage1 + [row(config="C2", rpm=30.0, beta=b) for b in (3.0, 4.0, -1.5)] + [
        row(config="C2", rpm=30.0, beta=5.0, regime="MU"), row(config="C2", rpm=30.0, beta=-2.0, regime="MD")]
    assert ps.bracketing(pd.DataFrame(ends))[0] == []
    # an uncertain end waits for its second seed; uncertain at both, the step goes past it
    unsure = [dict(r, uncertain=r["beta"] == -1.0) for r in stage1]
    tables, lines = ps.bracketing(pd.DataFrame(unsure))
    assert tables == [] and any("rerun-uncertain first" in line for line in lines)
    both = unsure + [row(config="C2", rpm=30.0, beta=-1.0, uncertain=True, seed=20011)]
    tables, lines = ps.bracketing(pd.DataFrame(both))
    assert _planned(tables) == [("C2", 30.0, -1.5)] and any("uncertain at 2 of 2 seeds" in line for line in lines)
    # the drum's limit: C0 (Rd/Rp 10/3) cannot go past beta 3 or below -3
    c0 = [row(config="C0", rpm=10.0, beta=b) for b in (-3.0, -2.5, -2.0, -1.5, *ps.BETAS, 3.0)]
    tables, lines = ps.bracketing(pd.DataFrame(c0))
    assert tables == []
    assert any(line.startswith("C0 10 rpm above") and "beta 4 leaves the drum" in line for line in lines)
    assert any(line.startswith("C0 10 rpm below") and "beta -3.5 leaves the drum" in line for line in lines)
    # a column whose stage 1 is not whole is not stepped from
    tables, lines = ps.bracketing(pd.DataFrame([row(beta=b) for b in ps.BETAS[1:]]))
    assert tables == [] and lines == [f"{len(ps.CONFIGS) * len(ps.RPMS)} column(s) wait for their stage 1 (pending)"]


def test_flowing_layer_claims_read_the_table_beside_the_summary(tmp_path):
    rows = [row(config="C2", rpm=r, beta=b, regime="MU" if (b == 3.0 and r == 10.0) else "BF")
            for r in (10.0, 20.0, 30.0) for b in (3.0, 4.0)]
    study = study_of(rows, tmp_path)
    assert verdict(study, "layer_fr").verdict.startswith("cannot tell")
    assert "layer_reach" not in {c.key for c in ps.claims(study)}
    # the layer deepens with Fr (30 mm per 0.1 of Fr); the reach of each run is set, one call against it
    reach = {(10.0, 3.0): 1.2, (10.0, 4.0): 1.3, (20.0, 3.0): 0.8, (20.0, 4.0): 0.95, (30.0, 3.0): 0.6, (30.0, 4.0): 0.8}
    layers = [{"run": r["run"], "layer_depth": 0.07 + 0.3 * r["froude"], "reach": reach[(r["rpm"], r["beta"])]}
              for r in rows]
    pd.DataFrame(layers).to_csv(tmp_path / ps.LAYER_FILE, index=False)
    study = study_of(rows, tmp_path)
    fr = verdict(study, "layer_fr")
    assert fr.verdict == "holds" and "slope 0.3 " in fr.measured
    reach_claim = verdict(study, "layer_reach")
    # the BF at 10 rpm beta 4 (reach 1.3) is the one exception of six: 83 % < 90 %
    assert reach_claim.verdict == "does not hold" and "5 of 6 calls" in reach_claim.measured
    assert "C2 10 rpm beta 4 (BF, reach 1.30" in reach_claim.measured


def test_rerun_selection():
    rows = [row(beta=0.0, uncertain=True), row(beta=0.5, uncertain=False), row(beta=1.0, uncertain=None),
            row(beta=1.5, uncertain=True), row(beta=1.5, uncertain=False, seed=20011, regime="BF"),
            row(beta=2.0, uncertain=False, regime="BF"), row(beta=2.0, uncertain=False, seed=20011, regime="MU")]
    tables, lines = ps.rerun_selection(pd.DataFrame(rows))
    assert sorted(t["fill"]["beta"] for t in tables) == [0.0, 1.0]  # uncertain, and not recorded
    assert all(t["numerics"]["seed"] == ps.SECOND_SEED and t["name"].endswith(f"_seed{ps.SECOND_SEED}")
               for t in tables)
    assert any("beta 2" in l and "higher fidelity" in l for l in lines)
    assert not any("beta 1.5" in l for l in lines)  # its second seed stands
    # for a higher fidelity: only the point whose seeds disagree, without a seed of its own
    tables, lines = ps.rerun_selection(pd.DataFrame(rows), at_fidelity="standard")
    assert [t["fill"]["beta"] for t in tables] == [2.0]
    assert "numerics" not in tables[0] and any(l.endswith("-> standard") for l in lines)
    with pytest.raises(ConfigError, match="bogus"):
        ps.rerun_selection(pd.DataFrame(rows), at_fidelity="bogus")


def test_rerun_at_fidelity_skips_the_points_the_higher_record_has():
    rows = [row(beta=b, uncertain=True, seed=s) for b in (1.0, 2.0) for s in (10007, 20011)]
    higher = pd.DataFrame([row(beta=2.0, uncertain=True, fidelity="standard")])
    tables, lines = ps.rerun_selection(pd.DataFrame(rows), at_fidelity="standard", higher=higher)
    assert [t["fill"]["beta"] for t in tables] == [1.0]
    assert any("beta 2" in l and l.endswith("run at standard: BF (uncertain)") for l in lines)
    # a call at another preset is not the one asked for: the point is listed for this one
    tables, _ = ps.rerun_selection(pd.DataFrame(rows), at_fidelity="paper", higher=higher)
    assert sorted(t["fill"]["beta"] for t in tables) == [1.0, 2.0]
    # without a preset (progress), a higher-fidelity call settles a point only when it is certain
    _, lines = ps.rerun_selection(pd.DataFrame(rows), higher=higher)
    assert sum("rerun at a higher fidelity" in l for l in lines) == 2
    assert any(l.endswith("run at standard: BF (uncertain); still uncertain: rerun at a higher fidelity") for l in lines)
    _, lines = ps.rerun_selection(pd.DataFrame(rows), higher=higher.assign(uncertain=False))
    assert sum("rerun at a higher fidelity" in l for l in lines) == 1
    # the campaign's own fidelity in the higher record is not a higher fidelity
    _, lines = ps.rerun_selection(pd.DataFrame(rows).assign(fidelity="fast"),
                                  higher=higher.assign(uncertain=False, fidelity="fast"))
    assert sum("rerun at a higher fidelity" in l for l in lines) == 2


def test_rerun_at_fidelity_cli_writes_the_grid_and_refuses_unknown_presets(tmp_path, capsys):
    rows = [row(beta=2.0, uncertain=True), row(beta=2.0, uncertain=True, seed=20011)]
    src = tmp_path / "summary.csv"
    pd.DataFrame(rows).to_csv(src, index=False)
    grid = tmp_path / "hf.toml"
    assert ps.main(["rerun-uncertain", str(src), "--at-fidelity", "paper", "--write", str(grid)]) == 0
    assert "--fidelity paper --out runs-paper/" in capsys.readouterr().out
    assert "--fidelity paper" in grid.read_text() and grid.read_text().count("[[scene]]") == 1
    with pytest.raises(ConfigError):
        ps.main(["rerun-uncertain", str(src), "--at-fidelity", "bogus"])
    higher = tmp_path / "higher.csv"
    pd.DataFrame([row(beta=2.0, uncertain=False, fidelity="paper")]).to_csv(higher, index=False)
    assert ps.main(["rerun-uncertain", str(src), "--at-fidelity", "paper", "--higher", str(higher),
                    "--write", str(grid)]) == 0
    assert "run at paper: BF" in capsys.readouterr().out and "[[scene]]" not in grid.read_text()


def test_committed_grid_file_is_the_plan_and_parses(tmp_path):
    from drumlig.render.grid import grid_from_toml

    assert ps.GRID_FILE.read_text() == ps.grid_toml(ps.plan_points(), ps._plan_header())
    points = grid_from_toml(ps.GRID_FILE)
    assert len(points) == 4 * 4 * 7
    assert {p.table["motion"]["rpm"] for p in points} == {10.0, 20.0, 30.0, 40.0}
    assert {p.table["geometry"]["config"] for p in points} == {"C0", "C1", "C2", "C3"}
    tables, _ = ps.rerun_selection(pd.DataFrame([row(uncertain=True)]))
    path = tmp_path / "rerun.toml"
    path.write_text(ps.grid_toml(tables, "x"))
    assert grid_from_toml(path)[0].table["numerics"]["seed"] == ps.SECOND_SEED


def test_committed_causes_file_is_the_plan():
    from drumlig.render.grid import grid_from_toml

    pts = grid_from_toml(ps.CAUSES_FILE)
    assert len(pts) == len(ps.cause_points())
    assert {p.name.split("_")[0] for p in pts} == {f"cause-{c}" for c in ps.CAUSES}


def test_a_cause_that_counts_more_beads_leaves_out_the_fills_that_crowd_the_drum():
    names = {t["name"] for t in ps.cause_points()}
    assert "cause-stillh0_C1_rpm20_b3.00" in names and "cause-stillh0_C1_rpm20_b4.00" not in names
    assert "cause-slab_C1_rpm20_b4.00" in names  # the campaign's own count fits
    # C1 beta 4 at 0.59: the turning bed needs more than the whole annulus
    assert not ps._turning_bed_fits("C1", 4.0, {"fill": {"bed_packing": 0.59}})
    assert ps._turning_bed_fits("C1", 4.0, {"fill": {"bed_packing": 0.55}})


def test_grid_file_keeps_a_nested_section(tmp_path):
    """The friction-angle cause sets particles.material.friction: a nested table must reach the
    rendered scene, not a string of its dict."""
    from drumlig.render.grid import grid_from_toml
    from drumlig.render.scene import Scene

    table = next(t for t in ps.cause_points() if t["name"].startswith("cause-fricangle_C2"))
    path = tmp_path / "fric.toml"
    path.write_text(ps.grid_toml([table], "x"))
    scene = Scene.from_dict(grid_from_toml(path)[0].table)
    assert scene.particles.material.friction == pytest.approx(math.tan(0.7), abs=1e-4)
    assert scene.wall.friction == pytest.approx(math.tan(0.8), abs=1e-4)


def test_cause_shift(tmp_path):
    base = [row(config="C2", beta=b, regime="MU" if b >= 2 else "BF") for b in ps.BETAS]
    cause = [row(config="C2", beta=b, regime="MU" if b >= 1 else "BF", run=f"cause-slab_C2_rpm20_b{b:.2f}")
             for b in ps.BETAS]
    shifts = ps.cause_shifts(study_of(cause, tmp_path, name="c.csv"), study_of(base, tmp_path, name="b.csv"))
    r = shifts[shifts["boundary"] == "BF|MU"].iloc[0]
    assert r["cause"] == "slab" and r["shift"] == pytest.approx(-1.0) and r["verdict"] == "shifts"


def test_boundary_where_the_share_crosses_its_threshold(tmp_path):
    """BF at beta 3 (s 0.3) and MU at 4 (s 0.05): the bracket's midpoint is 3.5, and s reaches
    0.1 at 3.8 on the line between them; a cause whose s crosses at 3.6 shifts it by -0.2."""
    base = [row(beta=3.0, regime="BF", under_share=0.30), row(beta=4.0, regime="MU", under_share=0.05),
            row(beta=-1.0, regime="MD", under_share=0.99), row(beta=-0.5, regime="BF", under_share=0.60)]
    b = ps.boundaries(ps.points(study_of(base, tmp_path))).set_index("kind")
    assert b.loc["BF|MU", "beta"] == 3.5 and b.loc["BF|MU", "beta_iso"] == pytest.approx(3.8)
    assert b.loc["MD|BF", "beta_iso"] == pytest.approx(-1.0 + 0.5 * 0.09 / 0.39)
    cause = [row(beta=3.0, regime="BF", under_share=0.25, run="cause-slab_C2_rpm20_b3.00"),
             row(beta=4.0, regime="MU", under_share=0.0, run="cause-slab_C2_rpm20_b4.00")]
    shifts = ps.cause_shifts(study_of(cause, tmp_path, name="c.csv"), study_of(base, tmp_path, name="b.csv"))
    r = shifts.iloc[0]
    assert r["shift"] == 0.0 and r["iso_shift"] == pytest.approx(-0.2)
    md = ps.causes_markdown(pd.DataFrame(columns=["cause"]), shifts)
    assert "| BF\\|MU |" in md and "3.80 → 3.60" in md
    # a call the shares do not straddle (made by the second criterion) has no crossing
    assert math.isnan(ps._crossing(np.array([0.0, 1.0]), np.array([0.3, 0.2]), 0.1))


def test_share_threshold_either_way_round_and_zero_errors(tmp_path):
    assert ps.share_threshold("MU|BF") == ps.share_threshold("BF|MU") == ps.S_LOW
    assert ps.share_threshold("BF|MD") == ps.S_HIGH and math.isnan(ps.share_threshold("MD|MU"))
    # MU below BF (a column that comes back to Biflow): the crossing is found all the same
    b = ps.boundaries(ps.points(study_of([row(beta=3.0, regime="MU", under_share=0.08),
                                          row(beta=4.0, regime="BF", under_share=0.11)], tmp_path)))
    assert b["kind"].iloc[0] == "MU|BF" and b["beta_iso"].iloc[0] == pytest.approx(3.0 + 2 / 3)
    # errors of zero give a line but no error, and no verdict
    k, se = ps.weighted_slope(np.array([0.0, 1.0, 2.0]), np.array([0.0, 1.0, 2.0]), np.zeros(3))
    assert k == pytest.approx(1.0) and math.isnan(se)
    fx = ps.froude_effect(study_of([row(rpm=r, beta=1.0, under_share=0.4 + 0.01 * r) for r in (10.0, 20.0)],
                                   tmp_path, name="z.csv"))
    assert fx["verdict"].iloc[0] == "n/a (no error)"
    # the cause page passes its floor: then the same runs have an error, and a verdict
    fx = ps.froude_effect(study_of([row(rpm=r, beta=1.0, under_share=0.4 + 0.01 * r) for r in (10.0, 20.0)],
                                   tmp_path, name="z.csv"), floor=0.01)
    assert fx["slope_err"].iloc[0] == pytest.approx(math.hypot(0.01, 0.01) / (ps.froude(20.0) - ps.froude(10.0)))
    assert fx["verdict"].iloc[0] == "s rises as Fr rises"


def test_cause_share_shift_is_the_iso_share_move(tmp_path):
    """Baseline s = 0.6 - 0.1 beta (no boundary on the grid); a cause lowering s by 0.2 at beta 2
    moves the lines of constant s, and the MU boundary, by -ds/k = -2 in beta; one within its
    spread is noise; one crossing s_high changes the call."""
    base = [row(beta=b, under_share=0.6 - 0.1 * b, under_share_rev_std=0.01) for b in ps.BETAS]
    base += [row(rpm=40.0, beta=b, under_share=0.5 + 0.002 * (-1) ** i, under_share_rev_std=0.01)
             for i, b in enumerate(ps.BETAS)]  # flat: s sets no scale in beta
    cause = [row(rpm=40.0, beta=2.0, under_share=0.3, under_share_rev_std=0.01, run="cause-wall05_C2_rpm40_b2.00"),
             row(beta=2.0, under_share=0.2, under_share_rev_std=0.01, run="cause-wall05_C2_rpm20_b2.00"),
             row(beta=1.0, under_share=0.505, under_share_rev_std=1e-7, run="cause-wall05_C2_rpm20_b1.00"),
             row(beta=-1.0, regime="MD", under_share=0.95, under_share_rev_std=0.01, run="cause-slab_C2_rpm20_b-1.00")]
    t = ps.cause_share_shifts(study_of(cause, tmp_path, name="c.csv"), study_of(base, tmp_path, name="b.csv"))
    at = {(r.cause, r.beta): r for r in t[t["rpm"] == 20.0].itertuples()}
    hi = at[("wall05", 2.0)]
    assert hi.ds == pytest.approx(-0.2) and hi.slope == pytest.approx(-0.1) and hi.slope_n == 2  # the end
    assert at[("wall05", 1.0)].slope_n == 3 and at[("wall05", 1.0)].slope == pytest.approx(-0.1)
    assert hi.beta_shift == pytest.approx(-2.0) and hi.verdict == "moves s"
    assert hi.beta_to_mu == pytest.approx(3.0)  # s reaches 0.1 at beta 5
    assert hi.ds_err == pytest.approx(math.hypot(0.01, 0.01))
    assert at[("wall05", 1.0)].verdict == "within the noise"  # its own 1e-7 spread is floored at the pooled one
    pooled = 0.01 * math.sqrt(17 / 18)  # 14 baseline and 4 cause runs, one of them at 1e-7
    assert at[("wall05", 1.0)].ds_err == pytest.approx(math.hypot(pooled, 0.01))
    assert at[("slab", -1.0)].verdict == "changes the call"
    flat = t[(t["rpm"] == 40.0)].iloc[0]
    assert flat["ds"] == pytest.approx(-0.2, abs=0.003) and flat["verdict"] == "moves s"
    assert math.isnan(flat["beta_shift"]) and math.isnan(flat["beta_to_mu"])
    md = ps.causes_markdown(t, ps.cause_shifts(study_of(cause, tmp_path, name="c.csv"),
                                               study_of(base, tmp_path, name="b.csv")), cpu_s=3600.0)
    assert md.count("| `wall05` |") == 1 and "-2.00 ± " in md and "1.00 core-h" in md


def test_cause_share_shift_averages_seeds(tmp_path):
    """Two seeds of a cause point and of its baseline make one row: s averaged, the seed spread
    in its error beside the revolution spread."""
    base = [row(beta=b, under_share=0.6 - 0.1 * b, under_share_rev_std=0.01) for b in (-1.0, -0.5)]
    base += [row(beta=-1.0, under_share=0.74, under_share_rev_std=0.01, seed=20011, run="C2_b-1_seed20011")]
    cause = [row(beta=-1.0, under_share=s, under_share_rev_std=0.01, seed=seed, run=f"cause-minangle_C2_b-1_{seed}",
                 angle_of_repose=a) for s, seed, a in ((0.84, 1, 40.0), (0.88, 20011, 41.0))]
    t = ps.cause_share_shifts(study_of(cause, tmp_path, name="c.csv"), study_of(base, tmp_path, name="b.csv"))
    assert len(t) == 1
    r = t.iloc[0]
    assert (r.n_seeds, r.baseline_n_seeds) == (2, 2)
    assert r.s == pytest.approx(0.86) and r.baseline_s == pytest.approx(0.72)
    seed_sd = 0.04 / math.sqrt(2)  # both pairs differ by 0.04
    assert r.s_err == pytest.approx(math.hypot(0.01, seed_sd)) == pytest.approx(r.baseline_s_err)
    assert r.ds_err == pytest.approx(math.hypot(r.s_err, r.baseline_s_err))
    assert r.repose == pytest.approx(40.5) and math.isnan(r.baseline_repose)  # the baseline recorded none
    assert "(2 seeds)" in ps.causes_markdown(t, pd.DataFrame())


def test_froude_effect_is_the_slope_over_the_speeds(tmp_path):
    """s = 0.5 + 0.2 Fr at beta 1 over three speeds: the slope comes back, with the error a
    weighted line's; a column at one speed is left out; a flat column is within the noise."""
    rpms = (10.0, 20.0, 40.0)
    base = [row(rpm=r, beta=1.0, under_share=0.5 + 0.2 * ps.froude(r), under_share_rev_std=0.01) for r in rpms]
    base += [row(rpm=r, beta=2.0, under_share=0.4, under_share_rev_std=0.01) for r in rpms]
    base += [row(rpm=20.0, beta=0.0, under_share=0.45, under_share_rev_std=0.01)]
    fx = ps.froude_effect(study_of(base, tmp_path))
    assert list(fx["beta"]) == [1.0, 2.0]
    up, flat = fx.iloc[0], fx.iloc[1]
    fr = np.array([ps.froude(r) for r in rpms])
    assert up["slope"] == pytest.approx(0.2)
    assert up["slope_err"] == pytest.approx(0.01 / math.sqrt(((fr - fr.mean()) ** 2).sum()))
    assert up["verdict"] == "s rises as Fr rises" and up["s_min_rpm"] == 10.0
    assert flat["verdict"] == "within the noise" and flat["gap_to_mu"] == pytest.approx(0.3)
    md = "\n".join(ps.froude_markdown(fx))
    assert "+0.20 ± " in md and "1 of 2" in md and "(1 rising, 0 falling)" in md
    assert "0.400 (C2 10 rpm β 2), above the MU threshold by 0.300" in md


def test_share_slope_takes_one_neighbour_each_side():
    """Stage 1's step is 0.5 and stage 2's is 1: the local slope at beta 3 spans 2 to 4, at the
    column's end only the one neighbour, and a far beta never enters."""
    betas = list(ps.BETAS) + [3.0, 4.0]
    s = [0.9 if b < 0 else 0.5 if b <= 2 else 0.5 - 0.2 * (b - 2) for b in betas]
    col = pd.DataFrame({"beta": betas, "under_share": s, "under_share_err": 0.01})
    k, se, n, lo, hi = ps.share_slope(col, 3.0)
    assert (n, lo, hi) == (3, 2.0, 4.0) and k == pytest.approx(-0.2) and se == pytest.approx(0.01 / math.sqrt(2))
    k, _, n, lo, hi = ps.share_slope(col, 4.0)
    assert (n, lo, hi) == (2, 3.0, 4.0) and k == pytest.approx(-0.2)
    k, _, n, lo, hi = ps.share_slope(col, 1.0)
    assert (n, lo, hi) == (3, 0.5, 1.5) and k == pytest.approx(0.0)
    assert ps.share_slope(col[col["beta"] == 1.0], 1.0)[2] == 1
    assert math.isnan(ps.share_slope(col[col["beta"] != 1.0], 1.0)[0])  # no point there: no secant passed off as its slope


def test_weighted_slope_two_points_and_many():
    k, se = ps.weighted_slope(np.array([0.0, 2.0]), np.array([1.0, 0.0]), np.array([0.03, 0.04]))
    assert (k, se) == (pytest.approx(-0.5), pytest.approx(0.025))
    x = np.linspace(0, 1, 5)
    k, se = ps.weighted_slope(x, 3 * x + 1, np.full(5, 0.1))
    assert k == pytest.approx(3.0) and se == pytest.approx(0.1 / math.sqrt(((x - x.mean()) ** 2).sum()))
    # unequal errors: the precise points pull the line (the unweighted slope here is 1.9)
    x, y, sd = np.array([0.0, 1.0, 2.0, 3.0]), np.array([0.0, 1.0, 2.0, 6.0]), np.array([0.01, 0.01, 0.01, 1.0])
    w = 1 / sd**2
    xm = (w * x).sum() / w.sum()
    sxx = (w * (x - xm) ** 2).sum()
    k, se = ps.weighted_slope(x, y, sd)
    assert k == pytest.approx((w * (x - xm) * y).sum() / sxx) and se == pytest.approx(1 / math.sqrt(sxx))
    assert abs(k - 1.0) < 0.01 and abs(np.polyfit(x, y, 1)[0] - 1.9) < 1e-9


# ------------------------------------------------------------------------------ figures


def synthetic_profiles(runs):
    theta = np.arange(20) * 18.0
    out = []
    for k, run in enumerate(runs):
        speed = 0.05 + 0.25 * np.exp(-((theta + 9 - 140) / 30) ** 2) + 0.1 * np.exp(-((theta + 9 - 315) / 25) ** 2)
        pack = np.where((theta > 160) & (theta < 250), 0.05, 0.45)
        out.append(pd.DataFrame({"run": run, "bin": range(20), "theta_lo": theta, "theta_hi": theta + 18,
                                 "theta_mid": theta + 9, "speed_scaled": speed * (1 + 0.05 * k),
                                 "speed_scaled_std": 0.01, "packing": pack, "packing_std": 0.01,
                                 "v_theta": 0.1, "v_theta_std": 0.01, "count": 10.0}))
    return pd.concat(out, ignore_index=True)


def test_under_arc_check_counts_the_bottom_half_only(tmp_path):
    """Clockwise motion only on the front of the top half (bins at 9, 27, 45 deg): the whole ring
    counts it as flow under the pipe, s = 3 x 0.05 / (3 x 0.05 + 7 x 0.1); the bottom half does not."""
    theta = np.arange(20) * 18.0
    v = np.where(theta < 54, -0.05, np.where(theta < 180, 0.1, 0.0))
    prof = pd.DataFrame({"run": "C2_rpm20_b2.00", "bin": range(20), "theta_lo": theta, "theta_hi": theta + 18,
                         "theta_mid": theta + 9, "speed_scaled": np.abs(v) + 0.01, "speed_scaled_std": 0.01,
                         "packing": 0.4, "packing_std": 0.01, "v_theta": v, "v_theta_std": 0.01, "count": 10.0})
    study = study_of([row(beta=2.0), row(beta=1.0)], tmp_path, profiles=prof)
    check = ps.under_arc_check(study)
    assert len(check) == 1  # beta 1 is below min_beta, and has no profile besides
    r = check.iloc[0]
    assert r["s"] == pytest.approx(0.15 / 0.85) and r["s_arc"] == 0.0
    assert r["regime_arc"] == "MU" and r["front_top"] == pytest.approx(1.0) and r["back_bottom"] == 0.0
    text = "\n".join(ps.under_arc_markdown(check))
    assert "1 of 1 calls change with the bottom half alone: C2 20 rpm β 2" in text


def test_fig3_marks_where_the_share_crosses(tmp_path, monkeypatch):
    """The boundary's crossing (s 0.3 at beta 3, 0.05 at 4: 3.8) is drawn as its own marker."""
    monkeypatch.setattr(ps, "DPI", 50)
    rows = [row(beta=3.0, under_share=0.30), row(beta=4.0, regime="MU", under_share=0.05)]
    r = ps.fig3(study_of(rows, tmp_path), tmp_path / "figs")
    c2 = r.fig.axes[list(ps.CONFIGS).index("C2")]
    offsets = np.concatenate([c.get_offsets() for c in c2.collections if len(c.get_offsets())])
    assert any(np.allclose(o, [ps.froude(20.0), 3.8]) for o in offsets)
    assert "where s crosses the threshold" in [t.get_text() for t in r.fig.legends[0].get_texts()]


def test_figures_exist_with_labelled_axes(tmp_path, monkeypatch):
    monkeypatch.setattr(ps, "DPI", 50)  # small PNGs: the test checks files and labels, not pixels
    rows = [row(rpm=rpm, beta=b, uncertain=(b == 0.0)) for rpm in (10.0, 20.0) for b in (0.0, 0.5, 1.0)]
    rows += [row(rpm=20.0, beta=2.0, regime="MU"), row(config="C1", rpm=20.0, beta=1.0)]
    s = study_of(rows, tmp_path, profiles=synthetic_profiles([r["run"] for r in rows]))
    out = tmp_path / "figs"
    results = {n: f(s, out) for n, f in ps.FIGURES.items()}
    for n in ("fig3", "fig4", "fig5", "fig6", "fig7", "fig8", "fig9", "fig10"):
        r = results[n]
        assert [p.suffix for p in r.files] == [".png", ".pdf"], n
        assert all(p.stat().st_size > 500 for p in r.files), n
    labels = lambda r: " ".join(a.get_xlabel() + " " + a.get_ylabel() + " " + a.get_title() for a in r.fig.axes)
    assert "Froude" in labels(results["fig3"]) and r"\beta" in labels(results["fig3"])
    assert "R_d/R_p" in labels(results["fig3"])
    assert r"\theta" in labels(results["fig5"]) and "sqrt{2gR_d}" in labels(results["fig5"])
    assert "packing" in labels(results["fig9"])
    assert any("missing" in n and "Fr 0.201" in n for n in results["fig5"].notes)
    assert any("C3" in n for n in results["fig10"].notes)  # C3 not run: said
    # the profile figures share one legend outside the panels, one entry per value, in order
    for n, want in (("fig5", ["Fr 0.0224", "Fr 0.0894"]), ("fig7", [r"$\beta$ = 0", r"$\beta$ = 0.5", r"$\beta$ = 1"])):
        fig = results[n].fig
        assert not any(a.get_legend() for a in fig.axes), n
        assert [t.get_text() for t in fig.legends[0].get_texts()][:len(want)] == want, n
    # no leftovers of the atomic writes
    assert not [p for p in out.iterdir() if p.name.startswith(".")]


def test_summary_without_profiles_says_so(tmp_path):
    s = study_of([row(rpm=r) for r in (10.0, 20.0)], tmp_path)
    r = ps.fig5(s, tmp_path / "figs")
    assert r.files == [] and "no ring profiles" in r.notes[0]
    assert verdict(s, "z_packing").verdict.startswith("cannot tell")


def test_claims_markdown_has_one_row_per_claim(tmp_path):
    s = study_of(fr_rows(lambda r: 0.3, lambda r: 0.1 + 0.004 * r), tmp_path)
    text = ps.claims_markdown(s, ps.claims(s))
    table = [l for l in text.splitlines() if l.startswith("| ") and not l.startswith("| #")]
    assert len(table) == len(ps.claims(s)) >= 17
    assert "| **holds** |" in text


def test_collect_reads_run_folders(tmp_path):
    """A folder of runs: seed, fidelity, CPU and profile come from each run's own files."""
    src = ROOT / "docs" / "results" / "C2_rpm20_b0.50"
    runs = tmp_path / "runs"
    run = runs / "C2_fr0.089_b0.50"
    (run / "analysis").mkdir(parents=True)
    (run / "scene.toml").write_text((src / "scene.toml").read_text())
    (run / "analysis" / "ring_profile.csv").write_text((src / "ring_profile.csv").read_text())
    # a session killed with the machine records its wall time and ranks, not its CPU: kept apart
    (run / "status.json").write_text('{"state": "done", "cpu_time_s": 100.0, "history": [{"cpu_time_s": 20.5, '
                                     '"wall_time_s": 30.0}, {"cpu_time_s": null, "wall_time_s": 570.0, "np": 2}]}')
    pd.DataFrame([row(run=run.name, rpm=20.0, beta=0.5)]).drop(columns=["seed"]).to_csv(runs / "summary.csv",
                                                                                        index=False)
    info = ps.collect(runs, tmp_path / "out")
    assert info["cpu_s"] == pytest.approx(120.5) and info["profiles"] == 1
    assert info["cpu_unrecorded_s"] == pytest.approx(1140.0)
    assert ("120 core-s (0.03 core-h), and about 1140 core-s more in engine sessions killed with the machine"
            in ps.progress(ps.load_study(tmp_path / "out" / "summary.csv")))
    got = pd.read_csv(tmp_path / "out" / "summary.csv")
    assert got["seed"].iloc[0] == 10007 and got["path"].iloc[0] == f"RUNS/{run.name}"
    assert got["fidelity"].iloc[0] == "standard +revolutions=3"  # the reference run: 3 revolutions
    s = ps.load_study(tmp_path / "out" / "summary.csv")
    assert s.profiles is not None and len(s.profiles) == 20
    assert ps.fig4(s, tmp_path / "figs").files


def _fake_run(runs, name, src, cpu):
    run = runs / name
    (run / "analysis").mkdir(parents=True)
    (run / "scene.toml").write_text((src / "scene.toml").read_text())
    (run / "analysis" / "ring_profile.csv").write_text((src / "ring_profile.csv").read_text())
    (run / "status.json").write_text(f'{{"state": "done", "cpu_time_s": {cpu}}}')


def test_collect_keeps_the_record_of_runs_whose_folders_are_gone(tmp_path):
    """A second session's folder of runs (the first one's disk lost) adds to the committed record:
    runs no longer on disk stay, a run rendered anew but not yet run does not erase its call, and
    folders never started or still running add no row."""
    src = ROOT / "docs" / "results" / "C2_rpm20_b0.50"
    out = tmp_path / "out"
    first = tmp_path / "first"
    _fake_run(first, "C2_fr0.089_b0.50", src, 100.0)
    _fake_run(first, "C2_fr0.089_b1.00", src, 200.0)
    pd.DataFrame([row(run="C2_fr0.089_b0.50", beta=0.5), row(run="C2_fr0.089_b1.00", beta=1.0)]).drop(
        columns=["seed"]).to_csv(first / "summary.csv", index=False)
    ps.collect(first, out)
    second = tmp_path / "second"
    _fake_run(second, "C2_fr0.358_b0.50", src, 50.0)
    (second / "C2_fr0.089_b1.00" / "analysis").mkdir(parents=True)  # rendered again, not run
    (second / "C2_fr0.089_b1.00" / "scene.toml").write_text((src / "scene.toml").read_text())
    (second / "C2_fr0.201_b0.50").mkdir()  # rendered ahead of its turn: no status yet
    (second / "C2_fr0.201_b0.50" / "scene.toml").write_text((src / "scene.toml").read_text())
    _fake_run(second, "C2_fr0.022_b0.50", src, 10.0)
    (second / "C2_fr0.022_b0.50" / "status.json").write_text('{"state": "running", "cpu_time_s": 10.0}')
    pd.DataFrame([row(run="C2_fr0.358_b0.50", rpm=40.0, beta=0.5),
                  dict(row(run="C2_fr0.089_b1.00", beta=1.0), status="skipped", regime=None),
                  dict(row(run="C2_fr0.201_b0.50", rpm=30.0, beta=0.5), status="skipped", regime=None),
                  dict(row(run="C2_fr0.022_b0.50", rpm=10.0, beta=0.5), status="skipped", regime=None)]).drop(
        columns=["seed"]).to_csv(second / "summary.csv", index=False)
    info = ps.collect(second, out)
    got = pd.read_csv(out / "summary.csv").set_index("run")
    assert sorted(got.index) == ["C2_fr0.089_b0.50", "C2_fr0.089_b1.00", "C2_fr0.358_b0.50"]
    assert got.loc["C2_fr0.089_b1.00", "status"] == "analysed" and got.loc["C2_fr0.089_b1.00", "cpu_s"] == 200.0
    assert info["carried_from_record"] == 2 and info["cpu_s"] == pytest.approx(350.0)
    prof = pd.read_csv(out / "profiles.csv")
    assert prof.groupby("run").size().to_dict() == {r: 20 for r in got.index}
    # and the points it lacks are what a session renders next
    todo = ps.pending_points(pd.read_csv(out / "summary.csv"))
    left = {(t["geometry"]["config"], t["motion"]["rpm"], t["fill"]["beta"]) for t in todo}
    assert len(todo) == 109 and ("C2", 40.0, 0.5) not in left and ("C2", 10.0, 0.5) in left


def _add_section(run, depth, slope=1.0, intercept=0.03, cell=0.008, omega=2 * math.pi / 3, solid=None):
    """A section map of a bed turning with the drum (20 rpm, as the reference scene) under the
    surface y = slope x + intercept, with a flowing layer whose downhill velocity relative to the
    rotation falls linearly from 0.5 m/s to zero at ``depth``; and the surface fit. ``solid``: the
    bed's solid fraction under the surface, given a column of it and a bulk in the fit (None:
    neither, as in maps collected before the outline; "bulk only": the fit's bulk, no column)."""
    from drumlig.analyse.layer import surface_frame
    c = np.arange(-0.2 + cell / 2, 0.2, cell)
    x, y = (a.ravel() for a in np.meshgrid(c, c, indexing="ij"))
    p0, t, n, _ = surface_frame(slope, intercept)
    z = (x - p0[0]) * n[0] + (y - p0[1]) * n[1]
    inside = (z >= -cell) & (np.hypot(x, y) < 0.2)
    rel = 0.5 * np.clip(1 - z / depth, 0, None)
    vx, vy = np.where(inside, -omega * y + rel * t[0], np.nan), np.where(inside, omega * x + rel * t[1], np.nan)
    table = pd.DataFrame({"x": x, "y": y, "vx": vx, "vy": vy, "speed": np.hypot(vx, vy)})
    if isinstance(solid, float):
        table["solid_fraction"] = np.where((z >= 0) & (np.hypot(x, y) < 0.2), solid, 0.0)
    table.to_csv(run / "analysis" / "section.csv", index=False)
    bulk = "" if solid is None else f', "bulk": {0.6 if solid == "bulk only" else solid}'
    (run / "analysis" / "repose.json").write_text(f'{{"angle": 45.0, "slope": {slope}, "intercept": {intercept}{bulk}}}')


def test_collect_keeps_the_flowing_layer_of_runs_whose_folders_are_gone(tmp_path):
    src = ROOT / "docs" / "results" / "C2_rpm20_b0.50"
    out, first, second = tmp_path / "out", tmp_path / "first", tmp_path / "second"
    _fake_run(first, "C2_fr0.089_b2.00", src, 100.0)
    _add_section(first / "C2_fr0.089_b2.00", 0.07, solid="bulk only")  # no outline, the row stays
    _fake_run(first, "C2_fr0.089_b1.00", src, 100.0)  # no section map: no layer row
    pd.DataFrame([row(run="C2_fr0.089_b2.00", beta=2.0), row(run="C2_fr0.089_b1.00", beta=1.0)]).drop(
        columns=["seed"]).to_csv(first / "summary.csv", index=False)
    assert ps.collect(first, out)["layers"] == 1
    _fake_run(second, "C2_fr0.089_b3.00", src, 100.0)
    _add_section(second / "C2_fr0.089_b3.00", 0.03, solid=0.6)
    pd.DataFrame([row(run="C2_fr0.089_b3.00", beta=3.0, regime="MU")]).drop(columns=["seed"]).to_csv(
        second / "summary.csv", index=False)
    assert ps.collect(second, out)["layers"] == 2
    study = ps.load_study(out / "summary.csv")
    got = study.layers.set_index("run")
    assert got.loc["C2_fr0.089_b2.00", "layer_depth"] == pytest.approx(0.9 * 0.07, abs=1e-3)  # a tenth of the peak
    # the scene is the reference run's C2 (Rp 0.02 m): the pipe's bottom h + Rp = 0.0412 m below the surface,
    # the lab-frame velocity omega (h - z) + 0.5 (1 - z / 0.03) zero at z = (omega h + 0.5) / (omega + 0.5 / 0.03)
    # (the crossing lies within one 8 mm cell of the layer's kinked base, so the map's interpolation
    # blurs it by a few per cent; tests/test_layer.py checks the depths exactly)
    h, w = 0.03 / math.sqrt(2), 2 * math.pi / 3
    assert got.loc["C2_fr0.089_b3.00", "reach"] == pytest.approx((h + 0.02) / ((w * h + 0.5) / (w + 0.5 / 0.03)),
                                                                 rel=0.08)
    assert got.loc["C2_fr0.089_b3.00", "reach"] > 1 > got.loc["C2_fr0.089_b2.00", "reach"]
    assert got.loc["C2_fr0.089_b3.00", "regime"] == "MU"  # joined from the summary
    text = ps.layers_markdown([("The campaign", study)])
    assert "| C2_fr0.089_b2.00 | C2 20 rpm β 2 | BF" in text and "2 of 2 calls as the depths predict" in text
    # the near-pipe reading: normals 0.05 Rd from the wall of the C2 pipe (0.1 Rd), at +-0.15 Rd; the
    # synthetic layer is the same along the surface, so it reads the same reach
    assert ps.near_offsets(10.0) == (-0.15, 0.15)
    assert got.loc["C2_fr0.089_b3.00", "reach_near"] == pytest.approx(got.loc["C2_fr0.089_b3.00", "reach"], rel=0.03)
    assert "read at the pipe" in text and text.count("2 of 2 calls as the depths predict") == 2
    # the outline of the flow: the bed's top, on the 45-degree surface (a cell's interpolation), and
    # the reach on its line close to the fit's; the map without a solid fraction has none
    b3, b2 = got.loc["C2_fr0.089_b3.00"], got.loc["C2_fr0.089_b2.00"]
    assert b3["outline_angle"] == pytest.approx(45.0, abs=1.5) and b3["reach_outline"] == pytest.approx(b3["reach"], rel=0.1)
    assert b3["outline_rms_far"] < 0.004 and b3["outline_columns_far"] >= 5 and b3["outline_step_far"] < 0.016
    assert math.isnan(b3["outline_gap"])  # the synthetic fit records no surface heights to compare
    assert math.isnan(b2["outline_angle"]) and math.isnan(b2["reach_outline"]) and math.isnan(b2["outline_rms_far"])
    assert "1 of 1 calls as the depths predict" in text.split("on the outline")[1]
    # the central zone's columns: the synthetic bed turns with the drum under a layer flowing downhill,
    # so the plug is the bed below the layer, away from the axis, and the slow eye sits near the axis
    assert 0.5 * b3["material_area"] < b3["plug_area"] <= b3["material_area"]
    assert 0 < b3["slow_area"] < 0.2 * b3["material_area"] and b3["slow_radius"] < b3["plug_radius"]
    assert b3["slow_area_f15"] < b3["slow_area"] < b3["slow_area_f35"]
    assert math.isnan(b2["material_area"])  # no solid fraction: no material
    assert f"| {b3['outline_angle']:.1f}, {b3['reach_outline']:.2f}, {1e3 * b3['outline_rms_far']:.1f} [" in text
    fig = ps.fig_layer([("The campaign", study)], tmp_path / "figs")
    assert [f.suffix for f in fig.files] == [".png", ".pdf"] and all(f.stat().st_size > 0 for f in fig.files)
    ax = fig.fig.axes[0]
    assert "pipe's bottom" in ax.get_xlabel() and "uphill" in ax.get_ylabel()
    assert sum(len(c.get_offsets()) for c in ax.collections) == 2  # one marker per run
    near = fig.fig.axes[1]  # the near-pipe reading beside it
    assert "at the pipe" in near.get_title() and sum(len(c.get_offsets()) for c in near.collections) == 2
    # run again with a new call and no section map: the old depth does not stay beside the new call
    third = tmp_path / "third"
    _fake_run(third, "C2_fr0.089_b2.00", src, 100.0)
    pd.DataFrame([row(run="C2_fr0.089_b2.00", beta=2.0, regime="MU")]).drop(columns=["seed"]).to_csv(
        third / "summary.csv", index=False)
    assert ps.collect(third, out)["layers"] == 1
    assert list(pd.read_csv(out / ps.LAYER_FILE)["run"]) == ["C2_fr0.089_b3.00"]
    # a folder that has the run again without a call (its old maps still on disk) keeps the record's
    # row and depth, once: the depth follows the summary row it was measured with
    fourth = tmp_path / "fourth"
    _fake_run(fourth, "C2_fr0.089_b3.00", src, 100.0)
    _add_section(fourth / "C2_fr0.089_b3.00", 0.07)
    pd.DataFrame([dict(row(run="C2_fr0.089_b3.00", beta=3.0), status="skipped", regime=None)]).drop(
        columns=["seed"]).to_csv(fourth / "summary.csv", index=False)
    ps.collect(fourth, out)
    kept = pd.read_csv(out / ps.LAYER_FILE).set_index("run")
    assert list(kept.index) == ["C2_fr0.089_b3.00"] and kept.loc["C2_fr0.089_b3.00", "reach"] > 1  # the 0.03 m layer


def test_collect_keeps_a_called_run_whose_status_is_lost(tmp_path):
    """A run with a call in the folder's summary enters the record even without its status.json
    (copied without it, or left 'running' by a hard kill); one without a call and never started does not."""
    src = ROOT / "docs" / "results" / "C2_rpm20_b0.50"
    runs = tmp_path / "runs"
    _fake_run(runs, "C2_fr0.089_b0.50", src, 100.0)
    (runs / "C2_fr0.089_b0.50" / "status.json").unlink()
    _fake_run(runs, "C2_fr0.089_b1.00", src, 100.0)
    (runs / "C2_fr0.089_b1.00" / "status.json").write_text('{"state": "running"}')
    (runs / "C2_fr0.089_b2.00").mkdir()
    pd.DataFrame([row(run="C2_fr0.089_b0.50"), row(run="C2_fr0.089_b1.00", beta=1.0),
                  dict(row(run="C2_fr0.089_b2.00", beta=2.0), status="skipped", regime=None)]).drop(
        columns=["seed"]).to_csv(runs / "summary.csv", index=False)
    ps.collect(runs, tmp_path / "out")
    assert sorted(pd.read_csv(tmp_path / "out" / "summary.csv")["run"]) == ["C2_fr0.089_b0.50", "C2_fr0.089_b1.00"]


def test_pending_counts_only_the_campaign_preset_as_done(tmp_path, capsys):
    rows = [dict(row(beta=0.5), fidelity=ps.PRESET), dict(row(beta=1.0), fidelity="draft")]
    path = tmp_path / "summary.csv"
    pd.DataFrame(rows).to_csv(path, index=False)
    grid = tmp_path / "next.toml"
    assert ps.main(["pending", str(path), "--write", str(grid)]) == 0
    assert "111 of the 111 stage-1 point(s)" in capsys.readouterr().out  # the draft call is not the campaign's
    assert ps.main(["pending", str(path), "--fidelity", "draft", "--first", "3"]) == 0
    assert "3 of the 111" in capsys.readouterr().out
    assert grid.read_text().count("[[scene]]") == 111


def test_pending_points_come_most_wanted_first():
    todo = ps.pending_points(None)
    assert len(todo) == len(ps.plan_points())
    first = [(t["geometry"]["config"], t["fill"]["beta"]) for t in todo[:12]]
    assert set(first) == {("C2", b) for b in (1.0, 0.5, 0.0)}  # Figs. 4-9 before the rest
    groups = [t["geometry"]["config"] for t in todo[28:42]]
    assert set(groups) == {"C1", "C3"} and all(t["motion"]["rpm"] == 20.0 for t in todo[28:42])  # Fig. 10


def test_progress_counts_the_plan(tmp_path):
    rows = [row(config="C2", rpm=20.0, beta=b, regime="BF", cpu_s=100.0) for b in ps.BETAS]
    rows += [row(config="C1", rpm=10.0, beta=0.0, uncertain=True, cpu_s=50.0),
             dict(row(config="C1", rpm=10.0, beta=0.5), status="skipped", regime=None, cpu_s=np.nan)]
    text = ps.progress(study_of(rows, tmp_path))
    assert "Stage 1: 8 of 112 points" in text
    assert "Stage 2 (beta 3, 4): 2 point(s) to render now" in text  # C2 20 rpm: no MU by beta 2
    assert "Uncertain calls: 1 of 8; 1 second-seed run(s)" in text
    assert "Runs without a call: 1" in text and "750 core-s" in text
    assert "## At a higher fidelity" not in text
    # what a higher-fidelity record found for a point: its call, share and spread, the second criterion
    (tmp_path / "hf").mkdir()
    hf = [dict(row(config="C1", rpm=10.0, beta=0.0, uncertain=True, fidelity="standard", cpu_s=1300.0),
               under_share=0.851, under_share_rev_std=0.006, n_revolutions=3, second_regime="MD"),
          dict(row(config="C1", rpm=10.0, beta=1.0, fidelity="standard"), under_share=0.5, second_regime="BF")]
    text = ps.progress(study_of(rows, tmp_path), study_of(hf, tmp_path / "hf"))
    assert ("- C1 10 rpm beta 0 at standard: BF (uncertain), s 0.851 +- 0.006 over 3 revolutions; the second "
            "criterion says MD; 1300 core-s") in text
    assert "- C1 10 rpm beta 1 at standard: BF, s 0.500\n" in text + "\n"  # criteria agree: not said
    assert "Uncertain calls: 1 of 8; 1 second-seed run(s) to render, 0 point(s) for a higher fidelity" in text


def test_nothing_finished_yet_is_said_not_crashed_on(tmp_path, monkeypatch):
    monkeypatch.setattr(ps, "DPI", 30)
    s = study_of([dict(row(), regime=None, status="skipped", reason="still running")], tmp_path)
    assert all(c.verdict.startswith("cannot tell (0 runs") for c in ps.claims(s))
    for name in ("fig3", "fig4", "fig6", "fig10"):
        ps.FIGURES[name](s, tmp_path / "figs")
    assert (tmp_path / "figs" / "fig3_bed_behaviour.png").is_file()
    assert ps.cause_shifts(s, s).empty
    assert "Stage 1: 0 of 112" in ps.progress(s)


def test_the_surface_claims_read_the_surface_departure_from_its_line(tmp_path):
    rng = np.random.default_rng(5)
    rows = [row(config=c, rpm=rpm, beta=1.0) for c in ("C1", "C2", "C3") for rpm in (10.0, 30.0, 40.0)]
    rows += [row(config="C2", rpm=20.0, beta=1.0), row(config="C1", rpm=20.0, beta=1.0, uncertain=True)]

    def study(rms):
        """The record with the far-span rms (m) rms(row) for every run but C2 20 rpm (collected before)."""
        layers = [{"run": r["run"], "layer_depth": 0.07, "reach": 0.8, "outline_rms_far": rms(r), "outline_s_far": -1e-3,
                   "outline_bow_far": 2e-3}
                  for r in rows if not (r["config"] == "C2" and r["rpm"] == 20.0)]
        pd.DataFrame(layers).to_csv(tmp_path / ps.LAYER_FILE, index=False)
        return study_of(rows, tmp_path)

    # the rms grows with Fr (10 mm per 0.1 of Fr) and with the pipe
    s = study(lambda r: 1e-3 * (2 + 100 * r["froude"] + 10 / r["ratio"] + rng.normal(0, 0.05)))
    fr, pipe = verdict(s, "curvy_fr"), verdict(s, "curvy_pipe")
    assert fr.verdict == "holds" and fr.measured.startswith("rises: slope 100 ")
    assert "mm per unit Fr" in fr.measured and "9 of 11 runs have it" in fr.test  # uncertain and uncollected out
    assert "C1 beta 1: Fr 0.0224 " in fr.measured and "[-1.0, +2.0]" in fr.measured
    assert pipe.verdict == "holds" and "10 rpm beta 1: C3 " in pipe.measured and "bigger pipe" in pipe.test
    # the same with the pipe: flat in the pipe does not hold, rising with Fr still does
    s = study(lambda r: 1e-3 * (2 + 100 * r["froude"] + rng.normal(0, 0.05)))
    assert verdict(s, "curvy_pipe").verdict == "does not hold" and verdict(s, "curvy_fr").verdict == "holds"
    # a surface that steps between neighbouring columns (the detection jumping) is left out, and named
    layers = pd.read_csv(tmp_path / ps.LAYER_FILE)
    layers["outline_step_far"] = np.where(layers["run"].str.startswith("C1_rpm10"), 0.05, 0.004)
    layers.to_csv(tmp_path / ps.LAYER_FILE, index=False)
    c = verdict(study_of(rows, tmp_path), "curvy_fr")
    assert "9 of 11 runs have it" in c.test and "left out, 1 whose outline steps by more than 40 mm" in c.test
    assert "6 points in 2 series" in c.measured and "C1 beta 1" not in c.measured  # C1 is left with 2 speeds
    assert "C1_rpm10_b1.00" in c.test
    # flat in Fr does not hold; a record without the column cannot tell
    fr3 = np.array([ps.froude(rpm) for rpm in (10.0, 30.0, 40.0)])
    zigzag = dict(zip((10.0, 30.0, 40.0), np.cross(np.ones(3), fr3 - fr3.mean())))  # orthogonal to a line in Fr
    assert verdict(study(lambda r: 0.003 + 1e-3 * zigzag.get(r["rpm"], 0.0)), "curvy_fr").verdict == "does not hold"
    (tmp_path / ps.LAYER_FILE).unlink()
    assert verdict(study_of(rows, tmp_path), "curvy_pipe").verdict.startswith("cannot tell")


def test_the_central_zone_claim_reads_the_eye_s_share(tmp_path):
    rows = [row(config=c, rpm=rpm, beta=b) for c in ("C1", "C3") for rpm in (30.0, 40.0) for b in (0.0, 0.5, 1.0)]
    rows.append(row(config="C1", rpm=20.0, beta=1.0, uncertain=True))

    def study(eye, plug=lambda b: 400 + 200 * b, drop=(), keep=lambda r: True, flat35=False, empty=()):
        """Areas (cm^2) by beta: the material 700 + 140 beta, eye(beta) the slow eye, plug(beta)."""
        def areas(b):
            # scatter of 0.5 cm^2 orthogonal to a line in beta: it leaves each slope as given, with an error
            noise = {0.0: 0.5, 0.5: -1.0, 1.0: 0.5}[b]
            out = {"material_area": 1e-4 * (700 + 140 * b), "slow_area": 1e-4 * (eye(b) + noise),
                   "slow_radius": 0.06, "plug_area": 1e-4 * (plug(b) - noise), "plug_radius": 0.16}
            for sfx, f in ps.REGION_SENSITIVITY.items():
                out[f"slow_area{sfx}"] = out["slow_area"] * f / 0.25
            if flat35:  # the wider limit's eye a constant share: its own trend is flat
                out["slow_area_f35"] = 0.1 * out["material_area"]
            return out
        layers = [{"run": r["run"], "layer_depth": 0.07, "reach": 0.8, **areas(r["beta"])} for r in rows if keep(r)]
        for layer in layers:  # a map without material: left out, not divided by
            if layer["run"] in empty:
                layer.update(material_area=0.0, slow_area=0.0)
        pd.DataFrame(layers).drop(columns=list(drop)).to_csv(tmp_path / ps.LAYER_FILE, index=False)
        return verdict(study_of(rows, tmp_path), "central_beta")

    # the eye grows faster than the material: its share shrinks as beta drops, the band's grows
    rising = study(lambda b: 30 + 60 * b)
    assert rising.verdict == "holds", rising.measured
    assert rising.measured.startswith("the eye's share of the material rises with beta: slope ")
    assert "12 points in 4 series" in rising.measured and "12 of 13 runs" in rising.measured  # the uncertain call out
    assert "at 0.15 omega Rd rises; at 0.35 omega Rd rises" in rising.measured
    assert "the drum frame's plug" in rising.measured and "mean radius 0.80-0.80 Rd" in rising.measured
    # the eye's area grows with beta but only as the material does: a constant share does not hold,
    # although the area rises (the band grows with the fill as well)
    same = study(lambda b: 0.05 * (700 + 140 * b))
    assert same.verdict == "does not hold" and "share of the material flat with beta" in same.measured, same.measured
    assert "the eye's area rises" in same.measured and "the band's rises" in same.measured
    # an eye that grows as beta drops: the opposite of the paper
    assert study(lambda b: 80 - 40 * b).verdict == "does not hold"
    # the sensitivity is read on its own columns, and a map without material drops out
    side = study(lambda b: 30 + 60 * b, flat35=True, empty=(rows[0]["run"],))
    assert side.verdict == "holds" and "at 0.15 omega Rd rises; at 0.35 omega Rd flat" in side.measured
    assert "11 of 13 runs" in side.measured
    # a record without the sensitivity columns, or without three betas in a series: cannot tell
    assert study(lambda b: 30.0, drop=["slow_area_f15"]).verdict == "cannot tell (13 runs; no slow_area_f15)"
    two = study(lambda b: 30 + 60 * b, keep=lambda r: r["beta"] < 1)
    assert two.verdict.startswith("cannot tell") and "need 3 values of beta" in two.verdict


def test_the_far_surface_is_read_on_the_same_columns_at_every_pipe():
    rd, cell = 0.2, 0.008
    centres = np.arange(-rd + cell / 2, rd, cell)
    section = pd.DataFrame({"x": np.repeat(centres, 3), "y": np.tile([0.0, 0.01, 0.02], centres.size)})
    rows = {}
    for config, ratio in ps.CONFIGS.items():
        # the repose fit's columns: |x| < 0.6 Rd, outside the pipe's shadow (Rp + half a cell)
        x = centres[(np.abs(centres) < 0.6 * rd) & (np.abs(centres) >= rd / ratio + cell / 2)]
        y = 0.6 * x + 0.004 * np.exp(-(x / (rd / ratio)) ** 2)  # the pipe bends the surface near it
        rows[config] = ps.surface_far(section, {"angle": 31.0, "x": list(x), "y_surface": list(y)}, rd)
    assert len({r["surface_columns_far"] for r in rows.values()}) == 1  # one set of columns
    assert rows["C0"]["surface_columns_far"] == int(np.sum((np.abs(centres) < 0.12) & (np.abs(centres) > 0.064)))
    assert rows["C0"]["surface_rms_far"] > rows["C3"]["surface_rms_far"] > 0  # the bigger pipe reaches further
    assert math.isnan(ps.surface_far(section, {"angle": None}, rd)["surface_rms_far"])
    # the largest step between neighbouring far columns: a jump of 0.1 m at one column is seen
    x = centres[(np.abs(centres) < 0.12) & (np.abs(centres) >= 0.064)]
    y = 0.6 * x - 0.1 * (x < -0.09)
    assert ps.surface_far(section, {"angle": 31.0, "x": list(x), "y_surface": list(y)}, rd)["surface_step_far"] == \
        pytest.approx(0.1 + 0.6 * 0.008)
    # the +x columns against the wall (a drum filled far above its axis): one side is no shape
    x = centres[(centres > -0.12) & (centres < -0.064)]
    one_side = ps.surface_far(section, {"angle": 50.0, "x": list(x), "y_surface": list(1.2 * x)}, rd)
    assert math.isnan(one_side["surface_rms_far"]) and math.isnan(one_side["surface_s_far"])


def test_repose_wall_bench_redoes_the_fit_through_the_wall(tmp_path):
    from conftest import LAYER_OMEGA, section_map

    spec = importlib.util.spec_from_file_location("repose_wall", ROOT / "bench" / "repose_wall.py")
    rw = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(rw)
    run = tmp_path / "C2_fr0.089_b1.00"
    (run / "analysis").mkdir(parents=True)
    (run / "scene.toml").write_text(f"[inputs.geometry]\ndrum_radius = 0.2\nratio = 10.0\n[derived]\nomega = {LAYER_OMEGA}\n")
    (run / "analysis" / "regime.json").write_text('{"regime": "BF"}')
    section_map(1.0, 0.1, 0.07).to_csv(run / "analysis" / "section.csv", index=False)
    x = np.linspace(-0.11, 0.07, 19)
    xw = np.array([0.09, 0.10, 0.11])  # the bed against the wall: heights below the surface's line
    repose = {"angle": 45.0, "slope": 1.0, "intercept": 0.1, "x": list(x), "y_surface": list(x + 0.1),
              "x_wall": list(xw), "y_wall": list(np.sqrt(0.04 - xw**2) - 0.004)}
    (run / "analysis" / "repose.json").write_text(__import__("json").dumps(repose))
    row = rw.compare(run)
    assert row["wall_columns"] == 3 and row["columns"] == 19 and row["regime"] == "BF"
    assert row["angle_new"] == 45.0 and row["angle_old"] < 45.0  # the wall flattens the line
    slope, _ = np.polyfit(np.r_[x, xw], np.r_[x + 0.1, repose["y_wall"]], 1)
    assert row["angle_old"] == pytest.approx(math.degrees(math.atan(slope)))
    assert math.isfinite(row["reach_new"]) and row["reach_new"] != pytest.approx(row["reach_old"])
    # an analysis from before the wall record is not compared
    (run / "analysis" / "repose.json").write_text(__import__("json").dumps({k: v for k, v in repose.items()
                                                                             if k not in ("x_wall", "y_wall")}))
    assert rw.compare(run) is None


def test_a_point_uncertain_at_every_higher_preset_is_a_boundary_point():
    assert ps.presets_above({"fast"}) == ["standard", "paper"]
    assert ps.presets_above({"draft +mixing_rule=min_angle", "standard"}) == ["paper"]
    assert ps.presets_above({"paper"}) == [] and ps.presets_above(set()) == ["draft", "fast", "standard", "paper"]
    rows = [row(beta=b, uncertain=True, seed=s, fidelity="fast") for b in (1.0, 2.0) for s in (10007, 20011)]
    higher = pd.DataFrame([row(beta=2.0, uncertain=True, fidelity="standard")])
    _, lines = ps.rerun_selection(pd.DataFrame(rows), higher=higher)
    assert sum("rerun at a higher fidelity" in l for l in lines) == 2  # paper is left for beta 2
    both = pd.concat([higher, pd.DataFrame([row(beta=2.0, uncertain=True, fidelity="paper", regime="MD")])])
    tables, lines = ps.rerun_selection(pd.DataFrame(rows), higher=both)
    assert sum("rerun at a higher fidelity" in l for l in lines) == 1
    line = next(l for l in lines if "beta 2" in l)
    assert "run at standard: BF (uncertain); paper: MD (uncertain)" in line and "a point on a boundary" in line
    # a label with knobs counts as its preset, and a point run at the top preset alone is done too
    knobs = pd.DataFrame([row(beta=2.0, uncertain=True, fidelity="paper +revolutions=3")])
    _, lines = ps.rerun_selection(pd.DataFrame(rows), higher=knobs)
    assert sum("rerun at a higher fidelity" in l for l in lines) == 1
    # asked for paper, the point has its paper run: nothing to render for it
    tables, _ = ps.rerun_selection(pd.DataFrame(rows), at_fidelity="paper", higher=both)
    assert [t["fill"]["beta"] for t in tables] == [1.0]


def test_the_threshold_effect_reads_where_s_falls_through_each_level(tmp_path):
    # C2 20 rpm: s falls linearly from 0.5 at beta 1 to 0.0 at beta 3 (0.25 per unit beta), two seeds at beta 2
    shares = {1.0: 0.5, 1.5: 0.375, 2.0: 0.25, 3.0: 0.0}
    rows = [row(beta=b, under_share=v, under_share_rev_std=0.005, regime="MU" if v < 0.1 else "BF")
            for b, v in shares.items()]
    rows.append(row(beta=2.0, under_share=0.25, under_share_rev_std=0.005, seed=20011))
    rows += [row(config="C3", beta=b, under_share=0.5) for b in (1.0, 2.0)]  # never below 0.4: left out
    rows += [row(config="C1", beta=b, under_share=v) for b, v in ((1.0, 0.5), (2.0, 0.25))]  # below 0.3, not 0.1
    fx = ps.threshold_effect(study_of(rows, tmp_path))
    assert list(fx["config"]) == ["C1", "C2"]
    c1 = fx.iloc[0]
    assert math.isnan(c1["beta_at_0.1"]) and c1["beta_at_0.3"] == pytest.approx(1.8)
    r = fx.iloc[1]
    for level in ps.MU_LEVELS:
        assert r[f"beta_at_{level:g}"] == pytest.approx(1.0 + (0.5 - level) / 0.25)
    assert r["s_at_1.5"] == pytest.approx(0.375) and r["s_at_2"] == pytest.approx(0.25)
    text = "\n".join(ps.threshold_markdown(fx))
    assert "| C2 | 20 | 4 | 2.60 | 2.20 | 1.80 | 1.40 | 0.375 | 0.250 |" in text
    assert "| C1 | 20 | 2 | > 2 (not reached) | > 2 (not reached) | 1.80 | 1.40 | - | 0.250 |" in text
    assert "At β 1.5, the lowest fill where the paper has Monoflow-up, s is 0.375 to 0.375." in text
    assert "near-even split" not in text  # 0.375 < 0.4
    assert ps.threshold_markdown(pd.DataFrame()) == []
    high = ps.threshold_markdown(fx.iloc[1:].assign(**{"s_at_1.5": 0.45}))
    assert "In 1 of 1 columns (C2 20 rpm) it is 0.4 or more (0.450-0.450): a Monoflow-up call" in "\n".join(high)
    # the first fall, not a later one; a share at the level has not fallen through it; below from the start
    beta = np.array([0.0, 1.0, 2.0, 3.0])
    assert ps._first_fall(beta, np.array([0.5, 0.3, 0.45, 0.05]), 0.4) == pytest.approx(0.5)
    assert ps._first_fall(beta, np.array([0.5, 0.4, 0.4, 0.0]), 0.4) == pytest.approx(2.0)  # leaves the level at 2
    assert ps._first_fall(beta, np.array([0.05, 0.5, 0.3, 0.0]), 0.4) == -math.inf
    assert math.isnan(ps._first_fall(beta, np.full(4, 0.5), 0.4))
