"""The cost model calibrated on a user's finished runs: measured against predicted CPU."""

from __future__ import annotations

import math

import pytest

from drumlig.render.folder import render_run
from drumlig.render.scene import Fill, small_scene
from drumlig.run.cost import DEFAULT_COST_MODEL, calibrate, check_cost, measured_cpu, run_cost, unrecorded_cpu
from drumlig.run.state import write_status


def finished(tmp_path, mesh_cache, name, beta, cpu_sessions):
    run = render_run(small_scene(fill=Fill(beta=beta)), tmp_path, name=name, mesh_cache=mesh_cache)
    history = [{"state": "interrupted", "cpu_time_s": c} for c in cpu_sessions[:-1]]
    write_status(run, {"state": "done", "cpu_time_s": cpu_sessions[-1], "history": history})
    return run


def test_calibration_scales_the_model_to_the_measured_cpu(tmp_path, mesh_cache):
    a = finished(tmp_path, mesh_cache, "a", 0.5, [30.0, 50.0])   # resumed once: 80 CPU-s in all
    b = finished(tmp_path, mesh_cache, "b", 1.0, [120.0])
    pending = render_run(small_scene(fill=Fill(beta=0.0)), tmp_path, name="c", mesh_cache=mesh_cache)
    assert measured_cpu(a) == 80.0 and measured_cpu(pending) is None
    predicted = [run_cost(small_scene(fill=Fill(beta=b_)), DEFAULT_COST_MODEL).cpu_seconds for b_ in (0.5, 1.0)]
    check = check_cost([a, b, pending])
    assert check.n_runs == 2 and check.measured == 200.0
    assert check.predicted == pytest.approx(sum(predicted)) and check.factor == pytest.approx(200.0 / sum(predicted))
    model = calibrate([a, b, pending])
    # one factor on every term: the calibrated model predicts the two runs' measured CPU in all
    total = sum(run_cost(small_scene(fill=Fill(beta=b_)), model).cpu_seconds for b_ in (0.5, 1.0))
    assert total == pytest.approx(200.0, rel=1e-9)
    assert "calibrated on 2 finished run(s)" in model.provenance


def test_without_a_finished_run_the_built_in_model_stays(tmp_path, mesh_cache):
    pending = render_run(small_scene(), tmp_path, mesh_cache=mesh_cache)
    assert calibrate([pending]) is DEFAULT_COST_MODEL
    assert check_cost([pending]).n_runs == 0 and math.isnan(check_cost([]).factor)


def test_unrecorded_cpu_counts_the_killed_sessions_only():
    killed = {"cpu_time_s": None, "wall_time_s": 100.0, "np": 1}
    assert unrecorded_cpu({"state": "done", "cpu_time_s": 5.0, "wall_time_s": 9.0,
                               "history": [killed, {**killed, "np": 3}, "junk", {"cpu_time_s": None}]}) == 400.0
    # the session running now has no CPU time yet: not lost; a stopped one without it is
    assert unrecorded_cpu({"state": "running", "cpu_time_s": None, "wall_time_s": 50.0, "history": [killed]}) == 100.0
    assert unrecorded_cpu({"state": "killed", "cpu_time_s": None, "wall_time_s": 50.0, "np": "2"}) == 100.0
    assert unrecorded_cpu(None) == 0.0
