"""Zones and regime calls on synthetic ring profiles whose answer is known by construction."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from conftest import needs_engine, run_engine
from drumlig.errors import AnalysisError, ConfigError
from drumlig.analyse.regime import REGIMES, RegimeCall, RegimeOptions, classify, summary_record
from drumlig.analyse.zones import ZoneOptions, zone_metrics
from drumlig.analyse.arcs import in_arc

N = 20
THETA = 18.0 * np.arange(N) + 9.0  # bin centres
TOP = THETA < 180.0
BOTTOM = ~TOP


def make_profile(speed, v_theta, packing, count=None, std=0.01):
    """A ring profile with the contract's columns; empty bins (count 0) get NaN speeds."""
    k = np.arange(N)
    speed = np.broadcast_to(np.asarray(speed, dtype=float), (N,)).copy()
    v_theta = np.broadcast_to(np.asarray(v_theta, dtype=float), (N,)).copy()
    packing = np.broadcast_to(np.asarray(packing, dtype=float), (N,)).copy()
    if count is None:
        count = np.where(packing > 0.05, 40, 0)
    count = np.asarray(count)
    speed[count == 0] = np.nan
    v_theta[count == 0] = np.nan
    return pd.DataFrame({
        "bin": k, "theta_lo": 18.0 * k, "theta_hi": 18.0 * (k + 1), "theta_mid": THETA,
        "speed_scaled": speed, "speed_scaled_std": np.where(count == 0, np.nan, std),
        "v_theta": v_theta, "v_theta_std": np.where(count == 0, np.nan, std),
        "packing": packing, "packing_std": std, "count": count,
        "n_revolutions": 3, "n_frames": 60,
    })


def mu_profile():
    # fast flow over the top (ccw, v_theta > 0), bed carried slowly ccw underneath, no depletion
    v = np.where(TOP, 0.6, 0.03)
    return make_profile(np.where(TOP, 0.3, 0.02), v, np.where(TOP, 0.4, 0.55))


def md_profile():
    # bins 3..11 (54..216 deg) bare; clockwise flow under the pipe on the rest of the bottom
    depleted = (np.arange(N) >= 3) & (np.arange(N) <= 11)
    pack = np.where(depleted, 0.0, 0.5)
    v = np.where(BOTTOM, -0.3, 0.02)
    return make_profile(np.where(BOTTOM, 0.15, 0.01), v, pack), depleted


def bf_profile():
    # over: 0.4 m/s at packing 0.4; under: -0.2 m/s at packing 0.55 (s = 0.11 / 0.27)
    v = np.where(TOP, 0.4, -0.2)
    return make_profile(np.where(TOP, 0.25, 0.1), v, np.where(TOP, 0.4, 0.55))


# --------------------------------------------------------------------------- regimes


def per_rev_frame(profiles):
    """A per-revolution frame (rows per revolution and bin) from a list of profiles."""
    rows = []
    for rev, p in enumerate(profiles):
        q = p[["bin", "theta_lo", "theta_hi", "theta_mid", "count", "speed_scaled", "v_theta", "packing"]].copy()
        q.insert(0, "rev", rev)
        q["speed"] = q["speed_scaled"] * 2.0
        q["v_rho"] = 0.0
        rows.append(q)
    return pd.concat(rows, ignore_index=True)


def two_flux(s, v_under=0.3):
    """Over the pipe on bins 1..9 (ccw), under it on bins 10..19 (cw), packing 0.5 everywhere:
    F_over = 9 * v_over * 0.5 * 0.1, F_under = 10 * v_under * 0.5 * 0.1, under share exactly s."""
    v_over = 0.5 * v_under * (1.0 - s) / (0.45 * s)
    v = np.where(TOP, v_over, -v_under)
    v[0] = 0.0
    return make_profile(0.2, v, 0.5)


def even_biflow(under_over_ratio=1.0):
    """The issue's case: fluxes over and under equal (or ``ratio`` times larger under), with the
    back bins 8..13 (144..252 deg, 108 deg on top/back) depleted -- the wake of a Biflow."""
    k = np.arange(N)
    wake = (k >= 8) & (k <= 13)
    over = (k >= 1) & (k <= 7)
    under = (k >= 14) | (k == 0)
    pack = np.where(wake, 0.05, np.where(over, 0.4, 0.5))
    v_over = 0.4
    f_over = 7 * v_over * 0.4 * 0.1
    v_under = under_over_ratio * f_over / (7 * 0.5 * 0.1)
    v = np.where(over, v_over, np.where(under, -v_under, 0.0))
    return make_profile(np.abs(v), v, pack, count=np.where(wake, 2, 40)), f_over


def test_mu_flow_over_only():
    call = classify(mu_profile())
    assert call.regime == "MU"
    assert call.rule == "mu_share"
    ev = call.evidence
    # F_over = sum over 10 top bins of 0.6 * 0.4 * 18 / 180 = 0.24; nothing clockwise anywhere
    assert ev["F_over"] == pytest.approx(0.24)
    assert ev["F_under"] == 0.0
    assert ev["under_share"] == 0.0
    assert "MU" in call.reason and "s_low" in call.reason


def test_buried_pipe_is_mu_by_both_criteria():
    # high fill: every bin dense, the surface flow over the top, the bed carried ccw underneath
    call = classify(mu_profile(), per_revolution=per_rev_frame([mu_profile()] * 3))
    assert call.regime == "MU" and call.second["regime"] == "MU" and call.agree
    assert call.second["top_packing"] == pytest.approx(0.4)
    assert call.second["downhill_under_deg"] == 0.0
    # identical revolutions: zero spread, the share sits off both thresholds -> infinitely sure
    assert call.spread == 0.0 and call.margins == {"s_low": math.inf, "s_high": math.inf}
    assert not call.uncertain and call.uncertain_reasons == ()


def test_true_md_nothing_over_the_top():
    # bins 3..11 (54..216) bare; the front bins 0..2 head down the front face (cw), so no grain
    # moves over the pipe at all; clockwise flow under it on the bottom
    depleted = (np.arange(N) >= 3) & (np.arange(N) <= 11)
    v = np.where(depleted, np.nan, -0.3)
    prof = make_profile(0.15, v, np.where(depleted, 0.0, 0.5))
    revs = [make_profile(0.15, v * f, np.where(depleted, 0.0, 0.5)) for f in (0.9, 1.0, 1.1)]
    call = classify(prof, per_revolution=per_rev_frame(revs))
    assert call.evidence["F_over"] == 0.0 and call.evidence["under_share"] == 1.0
    assert call.regime == "MD" and call.rule == "md_share"
    assert call.second["regime"] == "MD" and call.second["rule"] == "top_bare" and call.agree
    assert call.second["top_packing"] == 0.0
    assert not call.uncertain


def test_md_flow_under_with_depleted_top_back():
    prof, depleted = md_profile()
    call = classify(prof)
    assert call.regime == "MD"
    assert call.rule == "md_share"
    ev = call.evidence
    assert ev["F_over"] == pytest.approx(3 * 0.02 * 0.5 * 0.1)  # top bins 0, 1, 2 are not bare
    # bottom bins 12..19 flow clockwise: 8 * 0.3 * 0.5 * 0.1
    assert ev["F_under"] == pytest.approx(8 * 0.3 * 0.5 * 0.1)
    assert ev["under_share"] > 0.9
    assert ev["depleted_bins"] == list(range(3, 12))
    assert ev["depleted_top_back_deg"] == pytest.approx(162.0)
    assert call.second["regime"] == "MD"
    zm = zone_metrics(prof)
    assert zm.zone3_bins == tuple(range(3, 12))
    assert zm.zone3_extent == pytest.approx(18.0 * depleted.sum())
    assert (zm.zone3_start, zm.zone3_end) == (54.0, 216.0)
    assert zm.zone3_run_extent == pytest.approx(162.0)


def test_bf_comparable_fluxes():
    call = classify(bf_profile())
    assert call.regime == "BF"
    ev = call.evidence
    assert ev["F_over"] == pytest.approx(10 * 0.4 * 0.4 * 0.1)
    assert ev["F_under"] == pytest.approx(10 * 0.2 * 0.55 * 0.1)
    assert ev["under_share"] == pytest.approx(0.11 / 0.27)
    assert call.second["regime"] == "BF" and call.second["downhill_under_deg"] == 180.0


@pytest.mark.parametrize("ratio", [1.0, 1.06, 1 / 1.06, 3.0])
def test_even_biflow_with_a_depleted_back_is_bf_whichever_flux_is_larger(ratio):
    # ratio 1.06 is the C2 point (0.059 m/s over, 0.062 under, 108 deg depleted), which
    # the former rule called MD; a depleted back alone is the zone III of a Biflow
    prof, f_over = even_biflow(ratio)
    revs = [even_biflow(ratio * f)[0] for f in (0.97, 1.0, 1.03)]
    call = classify(prof, per_revolution=per_rev_frame(revs))
    ev = call.evidence
    assert ev["F_over"] == pytest.approx(f_over) and ev["F_under"] == pytest.approx(ratio * f_over)
    assert ev["depleted_top_back_deg"] == pytest.approx(108.0)
    assert call.regime == "BF" and call.rule == "bf"
    assert call.second["regime"] == "BF" and call.agree
    assert not call.uncertain, call.reason  # far from both thresholds in units of its spread
    assert call.margins["s_high"] > 2.0 and call.margins["s_low"] > 2.0


def test_evidence_has_thresholds_fluxes_and_is_json():
    call = classify(bf_profile())
    for key in ("F_over", "F_under", "F_total", "under_share", "over_share", "top_packing",
                "downhill_under_deg", "creep_speed", "depleted_top_back_deg", "depleted_total_deg",
                "depletion_threshold", "over_flux_per_bin", "under_flux_per_bin"):
        assert key in call.evidence
    th = call.thresholds
    assert th["s_low"] == 0.10 and th["s_high"] == 0.90
    assert th["uncertain_margin"] == 2.0 and th["under_min_deg"] == 36.0 and th["creep_fraction"] == 0.05
    assert th["top_arc"] == [54.0, 126.0] and th["bottom_arc"] == [180.0, 360.0]
    assert th["zones"]["depletion_packing"] == 0.2
    # per-bin contributions add up to the fluxes, so a user can re-judge the call
    assert sum(call.evidence["over_flux_per_bin"]) == pytest.approx(call.evidence["F_over"])
    assert sum(call.evidence["under_flux_per_bin"]) == pytest.approx(call.evidence["F_under"])
    d = call.as_dict()
    for key in ("uncertain", "uncertain_reasons", "margins", "spread", "second", "agree"):
        assert key in d
    text = json.dumps(d)
    assert '"regime": "BF"' in text


def test_share_thresholds_move_the_call():
    prof = bf_profile()  # s = 0.407
    assert classify(prof, RegimeOptions(s_low=0.45, s_high=0.9)).regime == "MU"
    assert classify(prof, RegimeOptions(s_low=0.1, s_high=0.4)).regime == "MD"
    assert classify(prof, RegimeOptions(s_low=0.4, s_high=0.41)).regime == "BF"


def test_margins_are_in_revolution_spreads_and_flag_uncertain_calls():
    shares = [0.85, 0.87, 0.89]
    call = classify(two_flux(0.87), per_revolution=per_rev_frame([two_flux(s) for s in shares]))
    assert call.evidence["under_share"] == pytest.approx(0.87)
    assert call.evidence["under_share_per_rev"] == pytest.approx(shares)
    assert call.spread == pytest.approx(0.02)
    assert call.margins["s_high"] == pytest.approx(0.03 / 0.02)
    assert call.margins["s_low"] == pytest.approx(0.77 / 0.02)
    assert call.min_margin == pytest.approx(1.5)
    assert call.regime == "BF" and call.agree
    assert call.uncertain and "s_high 1.5" in call.uncertain_reasons[0]
    assert "UNCERTAIN" in call.reason
    # the factor is an option: at one spread the same call is certain
    loose = classify(two_flux(0.87), RegimeOptions(uncertain_margin=1.0),
                     per_revolution=per_rev_frame([two_flux(s) for s in shares]))
    assert loose.regime == "BF" and not loose.uncertain and "certain" in loose.reason
    # a tighter run of the same mean share is certain at the default factor
    tight = classify(two_flux(0.87), per_revolution=per_rev_frame([two_flux(s) for s in (0.869, 0.87, 0.871)]))
    assert tight.margins["s_high"] == pytest.approx(30.0) and not tight.uncertain


def test_without_a_spread_the_call_is_uncertain():
    call = classify(bf_profile())
    assert math.isnan(call.spread) and all(math.isnan(m) for m in call.margins.values())
    assert call.uncertain and "no revolution spread" in call.uncertain_reasons[0]
    one = classify(bf_profile(), per_revolution=per_rev_frame([bf_profile()]))
    assert one.uncertain and "1 revolution" in one.uncertain_reasons[0]


def test_second_criterion_disagreement_top_bare_but_flux_over_it():
    # dilute, fast grains skim the crown (packing 0.15 < 0.2: the top reads bare) while the
    # fluxes over and under are comparable: BF by the fluxes, MD by the occupancy
    k = np.arange(N)
    pack = np.where((k >= 3) & (k <= 6), 0.15, 0.5)
    v = np.where(TOP, 1.0, -0.3)
    prof = make_profile(0.3, v, pack)
    call = classify(prof, per_revolution=per_rev_frame([prof, prof]))
    assert call.regime == "BF" and call.second["regime"] == "MD" and call.second["rule"] == "top_bare"
    assert call.agree is False and call.uncertain
    assert any("second criterion says MD" in r for r in call.uncertain_reasons)
    assert call.second["margins"]["top_packing"] == math.inf  # identical revolutions


def test_second_criterion_disagreement_still_heap_on_the_crown():
    # grains rest on the crown (dense, v_theta 0) and everything that moves goes under the pipe:
    # no flux over it -> MD by the fluxes; the top is not bare -> BF by the second criterion
    v = np.where(TOP, 0.0, -0.3)
    prof = make_profile(0.1, v, 0.5)
    call = classify(prof)
    assert call.regime == "MD" and call.second["regime"] == "BF" and not call.agree
    assert "second criterion says BF" in call.reason


def test_creep_under_the_pipe_is_not_downhill_flow():
    # the bottom creeps clockwise at 1/60 of the flow over the top: below the 5 % floor
    v = np.where(TOP, 0.6, -0.01)
    prof = make_profile(0.1, v, np.where(TOP, 0.4, 0.55))
    call = classify(prof)
    assert call.regime == "MU" and call.second["regime"] == "MU" and call.second["downhill_under_deg"] == 0.0
    assert call.evidence["creep_speed"] == pytest.approx(0.03)
    no_floor = classify(prof, RegimeOptions(creep_fraction=0.0))
    assert no_floor.second["regime"] == "BF" and no_floor.agree is False


def test_one_downhill_bin_is_not_a_flow_under_the_pipe():
    v = np.where(TOP, 0.6, 0.05)
    v[15] = -0.3
    call = classify(make_profile(0.1, v, 0.5))
    assert call.second["downhill_under_deg"] == 18.0 and call.second["regime"] == "MU"
    assert classify(make_profile(0.1, v, 0.5), RegimeOptions(under_min_deg=18.0)).second["regime"] == "BF"


def test_under_flux_counts_clockwise_front_top_bins_by_default():
    v = np.where(TOP, 0.5, 0.0)
    v[[0, 1]] = -0.5  # grains heading down the front face and under the pipe
    prof = make_profile(0.2, v, 0.5)
    assert classify(prof).evidence["F_under"] == pytest.approx(2 * 0.5 * 0.5 * 0.1)
    bottom_only = classify(prof, RegimeOptions(under_arc=(180.0, 360.0)))
    assert bottom_only.evidence["F_under"] == 0.0
    assert bottom_only.regime == "MU"


def test_bed_carried_motion_below_is_not_under_flow():
    v = np.where(TOP, 0.5, 0.2)  # ccw below = carried by the rotating bed
    call = classify(make_profile(0.2, v, 0.5))
    assert call.evidence["F_under"] == 0.0
    assert call.regime == "MU" and call.second["regime"] == "MU"


def test_bare_pipe_without_flux_is_md_and_still_bed_raises():
    bare = make_profile(np.nan, np.nan, 0.0, count=np.zeros(N, int))
    call = classify(bare, per_revolution=per_rev_frame([bare, bare]))
    assert call.regime == "MD" and call.rule == "no_flux_top_bare"
    assert math.isnan(call.evidence["under_share"])
    assert call.margins == {"top_packing": math.inf} and not call.uncertain
    still = make_profile(0.0, 0.0, 0.55)
    with pytest.raises(AnalysisError, match="no downhill flux"):
        classify(still)


def test_per_revolution_evidence():
    per_rev = per_rev_frame([bf_profile(), bf_profile(), mu_profile()])
    call = classify(bf_profile(), per_revolution=per_rev)
    assert call.regime == "BF"
    ev = call.evidence
    assert ev["regime_per_rev"] == ["BF", "BF", "MU"]
    assert ev["second_regime_per_rev"] == ["BF", "BF", "MU"]
    assert ev["rev_agreement"] == pytest.approx(2 / 3)
    assert ev["under_share_per_rev"][2] == 0.0
    assert ev["under_share_per_rev"][0] == pytest.approx(0.11 / 0.27)
    assert ev["top_packing_per_rev"] == pytest.approx([0.4, 0.4, 0.4])
    assert ev["downhill_under_deg_per_rev"] == [180.0, 180.0, 0.0]
    assert call.spread == pytest.approx(np.std(ev["under_share_per_rev"], ddof=1))
    assert call.second["spreads"]["downhill_under_deg"] == pytest.approx(np.std([180, 180, 0], ddof=1))


def test_call_round_trips_through_json_with_infinite_margins():
    from drumlig.files import plain

    call = classify(mu_profile(), per_revolution=per_rev_frame([mu_profile()] * 2))
    text = json.dumps(plain(call.as_dict()))  # the way analysis writes regime.json
    back = RegimeCall.from_dict(json.loads(text))
    assert back.regime == call.regime and back.margins == {"s_low": math.inf, "s_high": math.inf}
    assert back.uncertain == call.uncertain and back.agree == call.agree
    assert back.second["regime"] == "MU" and back.second["margins"]["top_packing"] == math.inf
    # a regime.json of the former version (no certainty fields) reads as uncertain
    old = RegimeCall.from_dict({k: call.as_dict()[k] for k in ("regime", "rule", "reason", "evidence", "thresholds")})
    assert old.uncertain and math.isnan(old.min_margin)


def test_regimes_constant():
    assert set(REGIMES) == {"MU", "BF", "MD"}


# --------------------------------------------------------------------------- zones


def test_peaks_and_angles_located_exactly():
    speed = np.full(N, 0.05)
    speed[7] = 0.42   # zone I peak, 126..144 -> 135
    speed[3] = 0.30
    speed[17] = 0.12  # zone II peak, 306..324 -> 315
    speed[12] = 0.08
    zm = zone_metrics(make_profile(speed, 0.1, 0.5))
    assert zm.zone1_peak == pytest.approx(0.42) and zm.zone1_angle == 135.0
    assert zm.zone2_peak == pytest.approx(0.12) and zm.zone2_angle == 315.0
    assert zm.zone1_bins == tuple(range(1, 10))
    assert zm.zone2_bins == (0,) + tuple(range(10, 20))
    assert zm.zone3_bins == () and zm.zone3_extent == 0.0
    assert math.isnan(zm.zone3_start) and math.isnan(zm.zone3_end)


def test_depleted_bins_do_not_hold_peaks():
    speed = np.full(N, 0.05)
    speed[8] = 0.9     # a few saltating grains over a bare bin
    speed[6] = 0.35
    pack = np.full(N, 0.45)
    pack[8] = 0.05
    zm = zone_metrics(make_profile(speed, 0.1, pack, count=np.full(N, 3)))
    assert zm.zone1_peak == pytest.approx(0.35) and zm.zone1_angle == 117.0
    assert zm.zone3_bins == (8,)
    assert 8 not in zm.zone1_bins


def test_zone3_run_wrapping_through_zero():
    pack = np.full(N, 0.5)
    pack[[18, 19, 0, 1]] = 0.0
    zm = zone_metrics(make_profile(0.1, 0.1, pack))
    assert zm.zone3_bins == (0, 1, 18, 19)
    assert zm.zone3_extent == pytest.approx(72.0)
    assert (zm.zone3_start, zm.zone3_end) == (324.0, 36.0)
    assert zm.zone3_run_extent == pytest.approx(72.0)
    assert zm.zone3_runs == ((324.0, 36.0, 72.0),)


def test_zone3_two_runs_reports_widest_and_total():
    pack = np.full(N, 0.5)
    pack[[5]] = 0.0
    pack[[9, 10, 11]] = 0.0
    zm = zone_metrics(make_profile(0.1, 0.1, pack))
    assert zm.zone3_extent == pytest.approx(72.0)
    assert (zm.zone3_start, zm.zone3_end, zm.zone3_run_extent) == (162.0, 216.0, 54.0)
    assert zm.zone3_runs == ((90.0, 108.0, 18.0), (162.0, 216.0, 54.0))


def test_whole_ring_depleted():
    zm = zone_metrics(make_profile(np.nan, np.nan, 0.0, count=np.zeros(N, int)))
    assert zm.zone3_extent == pytest.approx(360.0)
    assert (zm.zone3_start, zm.zone3_end) == (0.0, 360.0)
    assert math.isnan(zm.zone1_peak) and math.isnan(zm.zone2_angle)
    assert zm.empty_bins == tuple(range(N))


def test_zone_mean_packing():
    pack = np.where(TOP, 0.4, 0.6)
    pack[0] = 0.6  # the front bin is zone II
    pack[9] = 0.0  # depleted
    zm = zone_metrics(make_profile(0.1, 0.1, pack))
    assert zm.zone1_mean_packing == pytest.approx(0.4)
    assert zm.zone2_mean_packing == pytest.approx(0.6)
    assert zm.zone3_mean_packing == pytest.approx(0.0)


def test_empty_bins_with_nan_packing_are_depleted():
    p = make_profile(0.2, 0.3, 0.5)
    p.loc[[8, 9], ["count"]] = 0
    p.loc[[8, 9], ["speed_scaled", "v_theta", "packing"]] = np.nan
    zm = zone_metrics(p)
    assert zm.zone3_bins == (8, 9) and zm.empty_bins == (8, 9)
    call = classify(p)
    assert call.evidence["bins_without_v_theta"] == [8, 9]
    assert call.evidence["F_over"] == pytest.approx(8 * 0.3 * 0.5 * 0.1)


def test_nan_packing_in_occupied_bin_raises():
    p = make_profile(0.2, 0.3, 0.5)
    p.loc[4, "packing"] = np.nan
    with pytest.raises(AnalysisError, match="no packing"):
        zone_metrics(p)


def test_relative_depletion_threshold():
    pack = np.full(N, 0.6)
    pack[10] = 0.25  # above the absolute 0.2, below half of the max 0.6
    p = make_profile(0.1, 0.1, pack)
    assert zone_metrics(p).zone3_bins == ()
    zm = zone_metrics(p, ZoneOptions(depletion_fraction_of_max=0.5))
    assert zm.zone3_bins == (10,)
    assert zm.depletion_threshold == pytest.approx(0.3)


def test_unsorted_rows_give_the_same_answer():
    p = bf_profile()
    shuffled = p.sample(frac=1.0, random_state=3)
    assert classify(shuffled).evidence["under_share"] == pytest.approx(classify(p).evidence["under_share"])
    assert zone_metrics(shuffled).zone1_angle == zone_metrics(p).zone1_angle


def test_as_dict_is_json():
    zm = zone_metrics(md_profile()[0])
    d = zm.as_dict()
    assert d["zone3_bins"] == list(range(3, 12))
    assert d["options"]["zone1_arc"] == [18.0, 180.0]
    json.dumps(d)


def test_summary_record():
    prof = bf_profile()
    rec = summary_record(zone_metrics(prof), classify(prof))
    assert rec["regime"] == "BF"
    assert set(rec) >= {"regime", "zone1_peak", "zone1_angle", "zone2_peak", "zone2_angle", "zone3_extent"}
    assert rec["under_share"] == pytest.approx(0.11 / 0.27)
    assert rec["uncertain"] is True and rec["second_regime"] == "BF" and rec["criteria_agree"] is True
    assert math.isnan(rec["margin_s_low"]) and rec["top_packing"] == pytest.approx(0.4)
    assert rec["downhill_under_deg"] == 180.0


# --------------------------------------------------------------------------- validation


def test_missing_column_raises():
    with pytest.raises(AnalysisError, match="v_theta"):
        classify(mu_profile().drop(columns=["v_theta"]))


def test_bins_must_tile_the_ring():
    with pytest.raises(AnalysisError, match="tile"):
        zone_metrics(mu_profile().drop(index=5))


def test_not_a_dataframe_raises():
    with pytest.raises(AnalysisError):
        zone_metrics({"bin": [0]})


@pytest.mark.parametrize("kwargs", [
    {"s_low": 0.9, "s_high": 0.8},
    {"s_high": 1.5},
    {"creep_fraction": 1.0},
    {"under_min_deg": 0.0},
    {"uncertain_margin": -1.0},
    {"top_arc": (90.0, 90.0)},
    {"bottom_arc": (0.0, 400.0)},
    {"over_arc": (10.0, 10.0)},
    {"under_arc": (0.0, 400.0)},
    {"flux_floor": -0.1},
])
def test_bad_regime_options(kwargs):
    with pytest.raises(ConfigError):
        RegimeOptions(**kwargs)


@pytest.mark.parametrize("kwargs", [
    {"depletion_packing": -0.1},
    {"depletion_packing": 1.2},
    {"depletion_fraction_of_max": 1.5},
    {"zone1_arc": (0.0,)},
])
def test_bad_zone_options(kwargs):
    with pytest.raises(ConfigError):
        ZoneOptions(**kwargs)


def test_config_error_is_value_error():
    with pytest.raises(ValueError):
        RegimeOptions(s_low=2.0)


def test_in_arc_wraps():
    t = np.array([0.0, 9.0, 17.9, 18.0, 179.0, 180.0, 359.0])
    assert in_arc(t, (180.0, 18.0)).tolist() == [True, True, True, False, False, True, True]
    assert in_arc(t, (0.0, 360.0)).all()


def test_regime_module_imports_neither_matplotlib_nor_meshio():
    code = "import sys, drumlig.analyse.regime; print('matplotlib' in sys.modules, 'meshio' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


# --------------------------------------------------------------------------- a tiny real scene


@needs_engine
def test_tiny_scene_call_has_margins_and_a_second_seed_agrees_where_certain(tmp_path_factory, mesh_cache):
    """The small scene (Rd 5 cm, ~200 beads) for two revolutions at two seeds, run by LIGGGHTS."""
    from drumlig.analyse.per_run import analyse_run
    from drumlig.render.scene import small_scene
    from drumlig.render.folder import render_run

    out = tmp_path_factory.mktemp("seeds")
    calls = []
    for seed in (10007, 20011):
        scene = small_scene().updated(numerics={"revolutions": 2.0, "seed": seed})
        run = render_run(scene, out, name=f"seed{seed}", mesh_cache=mesh_cache)
        proc = run_engine(run)
        assert proc.returncode == 0, (run / "log.screen").read_text()[-2000:]
        call = analyse_run(run).regime
        assert call is not None and call.regime in REGIMES
        assert len(call.evidence["under_share_per_rev"]) == 2 and math.isfinite(call.spread)
        assert set(call.margins) == {"s_low", "s_high"} and all(m >= 0 for m in call.margins.values())
        assert call.second["regime"] in REGIMES and isinstance(call.agree, bool)
        # the flag is exactly the documented rule
        assert call.uncertain == (call.min_margin < 2.0 or not call.agree)
        calls.append(call)
    if not (calls[0].uncertain or calls[1].uncertain):
        assert calls[0].regime == calls[1].regime, [c.reason for c in calls]
